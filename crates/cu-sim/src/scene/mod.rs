//! Procedural street scenes in the LiDAR frame (x forward, y left, z up, origin at the
//! sensor, which is mounted [`crate::SensorConfig::height`] above the ground).
//!
//! A scene is a straight street along x: lanes in both directions (traffic drives on the
//! right: +x for y < road centre), optional parking lanes, curbs and sidewalks raised by
//! 15 cm, building blocks, walls and open lots behind them, poles and trees on the
//! sidewalk, on a ground with a gentle slope, curvature and bumps. Cars and vans drive in
//! the lanes and are parked along the curbs (some turned at odd angles, some in
//! perpendicular rows in open lots); pedestrians walk on the sidewalks and sometimes cross;
//! cyclists ride near the curb.

mod builder;
mod layout_fit;
mod street;
mod traffic;

use crate::actors::{ActorKind, gauss};
use crate::layout::LayoutObject;
use crate::math as m;
use crate::mesh::{MatId, MeshBuilder};
use builder::{Builder, Footprint, Ground, layout_footprint};
use layout_fit::{layout_ground, layout_heading};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use traffic::add_procedural_actors;

/// How a surface returns laser light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Diffuse reflectivity in [0, 1] at normal incidence.
    pub albedo: f64,
    /// Probability that a return from this surface is lost (on top of the sensor's base
    /// dropout), in [0, 1].
    pub dropout: f64,
    /// Extra range noise (standard deviation, metres) of this surface, e.g. foliage.
    pub range_noise: f64,
    /// Diffuse floor of the incidence law: a hit at incidence cosine `c` returns
    /// `albedo * (floor + (1 - floor) c)`. Rough surfaces (asphalt, concrete, walls,
    /// foliage) keep 0.3 at grazing incidence; glossy paint and glass mirror more of a
    /// grazing beam away (0.15).
    pub diffuse_floor: f64,
}

/// [`Material::diffuse_floor`] of rough surfaces.
pub const ROUGH: f64 = 0.3;
/// [`Material::diffuse_floor`] of glossy paint and glass.
pub const GLOSSY: f64 = 0.15;

/// Material of the road surface.
pub const M_ASPHALT: MatId = 0;
/// Material of sidewalks and curbs.
pub const M_CONCRETE: MatId = 1;
/// Material of the ground beyond the sidewalks.
pub const M_GRASS: MatId = 2;
/// Material of poles.
pub const M_POLE: MatId = 3;
/// Material of tree trunks.
pub const M_TRUNK: MatId = 4;
/// Material of tree crowns.
pub const M_FOLIAGE: MatId = 5;
/// Material of vehicle windows.
pub const M_GLASS: MatId = 6;
/// Material of tyres.
pub const M_RUBBER: MatId = 7;
/// Material of clothing.
pub const M_CLOTH: MatId = 8;
/// Material of skin and hair.
pub const M_SKIN: MatId = 9;
/// Material of bicycle frames.
pub const M_METAL: MatId = 10;
/// Material of low walls.
pub const M_WALL: MatId = 11;
/// Material of chain-link and lattice fence panels: most of the beam passes through.
pub const M_FENCE: MatId = 12;

fn base_materials() -> Vec<Material> {
    let m = |albedo, dropout, range_noise| Material {
        albedo,
        dropout,
        range_noise,
        diffuse_floor: ROUGH,
    };
    vec![
        m(0.36, 0.02, 0.0),  // asphalt
        m(0.50, 0.0, 0.0),   // concrete
        m(0.45, 0.05, 0.01), // grass
        m(0.60, 0.0, 0.0),   // pole
        m(0.40, 0.0, 0.0),   // trunk
        m(0.50, 0.35, 0.08), // foliage: leaves let part of the beam through
        Material {
            // glass: mostly transmits or mirrors the beam away
            albedo: 0.04,
            dropout: 0.3,
            range_noise: 0.0,
            diffuse_floor: GLOSSY,
        },
        m(0.08, 0.1, 0.0),  // rubber
        m(0.45, 0.02, 0.0), // cloth
        m(0.50, 0.0, 0.0),  // skin
        m(0.70, 0.2, 0.0),  // thin metal tubes
        m(0.45, 0.0, 0.0),  // wall
        m(0.50, 0.65, 0.0), // fence panel
    ]
}

/// One labelled-class object of a scene, with its tight box in the LiDAR frame.
#[derive(Debug, Clone)]
pub struct Actor {
    /// Class.
    pub kind: ActorKind,
    /// Centre of the bottom face of the tight box, LiDAR frame, metres.
    pub bottom_center: [f64; 3],
    /// Tight box dimensions `[h, w, l]`, metres (l along the heading).
    pub dims: [f64; 3],
    /// Heading about the LiDAR z axis, radians (0 = along +x).
    pub yaw: f64,
    /// True for moving traffic, false for parked or standing objects.
    pub moving: bool,
    /// First triangle of this actor in [`Scene::mesh`].
    pub tri_start: usize,
    /// One past the last triangle of this actor in [`Scene::mesh`].
    pub tri_end: usize,
}

/// Street layout needed after the scene is built (lane markings' reflectance).
#[derive(Debug, Clone)]
pub struct RoadLayout {
    /// y of the road's centre line, metres.
    pub center_y: f64,
    /// Half width of the carriageway including parking lanes, metres.
    pub half_width: f64,
    /// Lane width, metres.
    pub lane_width: f64,
    /// Lanes per direction.
    pub lanes: usize,
    /// Heading of the street in the LiDAR frame, radians (the scene is built along x,
    /// then turned by this angle about the sensor).
    pub yaw: f64,
    /// A cross street: its centre x and half width (street frame), metres.
    pub cross: Option<(f64, f64)>,
}

/// A built scene: one triangle soup, the owner of each triangle and the actors.
#[derive(Debug, Clone)]
pub struct Scene {
    /// All triangles, static and actors, LiDAR frame.
    pub mesh: MeshBuilder,
    /// Per triangle: the index of its actor in [`Self::actors`], or [`STATIC`].
    pub owner: Vec<u32>,
    /// Material table indexed by [`MeshBuilder::mats`].
    pub materials: Vec<Material>,
    /// The objects of labelled classes.
    pub actors: Vec<Actor>,
    /// The road, for lane markings.
    pub road: RoadLayout,
    /// The ground is triangles `0..ground_tris` of [`Self::mesh`].
    pub ground_tris: usize,
}

/// The owner id of static-scene triangles.
pub const STATIC: u32 = u32::MAX;

impl Scene {
    /// Albedo at a hit point on material `mat` (adds lane markings to asphalt).
    pub fn albedo_at(&self, mat: MatId, p: [f64; 3]) -> f64 {
        let base = self.materials.get(mat as usize).map_or(0.2, |m| m.albedo);
        if mat != M_ASPHALT {
            return base;
        }
        let r = &self.road;
        // Back into the street frame.
        let (s, c) = m::sin_cos(r.yaw);
        let (x, y) = (c * p[0] + s * p[1], -s * p[0] + c * p[1]);
        if r.cross.is_some_and(|(xc, cw)| (x - xc).abs() < cw) {
            return base;
        }
        let v = y - r.center_y;
        // Solid centre line, dashed lane lines (3 m of 9 m), solid edge lines.
        let line = |c: f64| (v - c).abs() < 0.07;
        let dashed = x.rem_euclid(9.0) < 3.0;
        let edge = r.lanes as f64 * r.lane_width;
        let mut marked = line(0.0) || line(edge) || line(-edge);
        for k in 1..r.lanes {
            let c = k as f64 * r.lane_width;
            marked |= dashed && (line(c) || line(-c));
        }
        if marked { 0.6 } else { base }
    }
}

/// Builds a random scene whose static part reaches `extent` metres from the sensor, with
/// the ground `sensor_height` metres below it.
///
/// ```
/// use cu_sim::scene::{STATIC, build_scene};
/// use rand::SeedableRng;
/// use rand_chacha::ChaCha8Rng;
///
/// let scene = build_scene(&mut ChaCha8Rng::seed_from_u64(3), 1.73, 100.0);
/// // One owner per triangle: the static street, or the actor the triangle belongs to.
/// assert_eq!(scene.owner.len(), scene.mesh.len());
/// assert!(scene.owner[..scene.ground_tris].iter().all(|o| *o == STATIC));
/// assert!(!scene.actors.is_empty());
/// for (i, a) in scene.actors.iter().enumerate() {
///     assert!(scene.owner[a.tri_start..a.tri_end].iter().all(|o| *o == i as u32));
///     // Every actor stands near the ground, 1.73 m below the sensor.
///     assert!((a.bottom_center[2] + 1.73).abs() < 1.5);
/// }
/// // The same seed builds the same scene.
/// let again = build_scene(&mut ChaCha8Rng::seed_from_u64(3), 1.73, 100.0);
/// assert_eq!(again.mesh.verts, scene.mesh.verts);
/// ```
pub fn build_scene<R: Rng>(rng: &mut R, sensor_height: f64, extent: f64) -> Scene {
    build_scene_with(rng, sensor_height, extent, None, 0.0)
}

/// Like [`build_scene`]; with `layout`, the labelled objects are exactly those of the layout
/// (LiDAR frame) and the street, its ground, buildings, walls, vegetation and poles are
/// built around them: the street follows the vehicles' heading, the ground their bottoms,
/// and no static structure touches an object's footprint. No procedural object of a
/// labelled class is added then. `car_roof_gap` (metres, >= 0): every Car's roof is built
/// that much below its box's top, whose height stays the sampled (or the layout's) one
/// ([`crate::label::LabelConfig::car_roof_gap`]); at 0 the roof is the box's top.
pub fn build_scene_with<R: Rng>(
    rng: &mut R,
    sensor_height: f64,
    extent: f64,
    layout: Option<&[LayoutObject]>,
    car_roof_gap: f64,
) -> Scene {
    let lanes = if rng.random::<f64>() < 0.55 { 1 } else { 2 };
    let lane_width = rng.random_range(3.0..3.6);
    let parking = [rng.random::<f64>() < 0.6, rng.random::<f64>() < 0.45];
    let ego_lane = rng.random_range(0..lanes);
    let center_y = (ego_lane as f64 + 0.5) * lane_width + rng.random_range(-0.3..0.3);
    let park_w = 2.2;
    // Carriageway half width: lanes plus the wider parking lane (both sides symmetric).
    let half_width = lanes as f64 * lane_width
        + if parking[0] || parking[1] {
            park_w
        } else {
            0.3
        };
    let mut ground = Ground {
        z0: -sensor_height,
        slope_x: rng.random_range(-0.012..0.012),
        slope_y: rng.random_range(-0.004..0.004),
        curv: rng.random_range(-1.5e-4..1.5e-4),
        bumps: (0..3)
            .map(|k| {
                let wl = 12.0 + 10.0 * k as f64 + rng.random_range(0.0..8.0);
                let dir = rng.random_range(0.0..PI);
                let kk = std::f64::consts::TAU / wl;
                (
                    rng.random_range(0.01..0.04),
                    kk * m::cos(dir),
                    kk * m::sin(dir),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect(),
        curb: 0.15,
    };
    // The street's heading: mostly along the ego's, sometimes turned (a bend, the ego
    // turning); a cross street in some scenes.
    let mut yaw = if rng.random::<f64>() < 0.2 {
        rng.random_range(-0.5..0.5)
    } else {
        0.03 * gauss(rng)
    };
    // A layout, turned into the street frame (the scene is built along x).
    let mut placed: Vec<LayoutObject> = Vec::new();
    let mut half_width = half_width;
    if let Some(objects) = layout {
        if let Some(h) = layout_heading(objects) {
            yaw = h;
        }
        let (s, c) = m::sin_cos(yaw);
        placed = objects
            .iter()
            .map(|o| {
                let [x, y, z] = o.bottom_center;
                LayoutObject {
                    bottom_center: [c * x + s * y, -s * x + c * y, z],
                    yaw: cu_core::angle::wrap_angle(o.yaw - yaw),
                    ..o.clone()
                }
            })
            .collect();
        let (sx, sy, k) = layout_ground(&placed, sensor_height);
        ground.slope_x = sx;
        ground.slope_y = sy;
        ground.curv = k;
        // The carriageway reaches the vehicles near the street (not those in lots).
        for o in placed.iter().filter(|o| o.kind.is_vehicle()) {
            let v = (o.bottom_center[1] - center_y).abs() + o.dims[1] / 2.0 + 0.3;
            if v < 12.0 && o.bottom_center[0].abs() < 80.0 {
                half_width = half_width.max(v);
            }
        }
    }
    let procedural = layout.is_none();
    let cross = (rng.random::<f64>() < 0.45)
        .then(|| (rng.random_range(-35.0..60.0), rng.random_range(3.5..6.5)));
    let road = RoadLayout {
        center_y,
        half_width,
        lane_width,
        lanes,
        yaw,
        cross,
    };
    let mut b = Builder {
        rng,
        mesh: MeshBuilder::new(),
        owner: Vec::new(),
        materials: base_materials(),
        actors: Vec::new(),
        // The ego vehicle.
        taken: vec![Footprint {
            c: [0.0, 0.0],
            half: [3.0, 1.2],
            yaw: 0.0,
        }],
        ground,
        road,
        keep_out: placed.iter().map(layout_footprint).collect(),
        car_roof_gap,
    };
    let sidewalk_w: [f64; 2] = [b.rng.random_range(1.8..5.0), b.rng.random_range(1.8..5.0)];
    b.add_ground(extent, sidewalk_w[0].max(sidewalk_w[1]));
    let ground_tris = b.mesh.len();
    b.place_layout(&placed);
    let mut lots = Vec::new();
    let trees = b.rng.random::<f64>() < 0.75;
    for (i, side) in [-1.0, 1.0].into_iter().enumerate() {
        let facade = half_width + sidewalk_w[i];
        lots.push(b.add_frontage(side, facade, extent));
        b.add_poles_and_trees(side, sidewalk_w[i], extent, trees);
        b.add_street_clutter(side, sidewalk_w[i], extent);
    }
    if procedural {
        add_procedural_actors(&mut b, &lots, sidewalk_w, parking, park_w, extent);
    }
    let mut scene = Scene {
        mesh: b.mesh,
        owner: b.owner,
        materials: b.materials,
        actors: b.actors,
        road: b.road,
        ground_tris,
    };
    turn_about_sensor(&mut scene, yaw);
    scene
}

/// Turns a scene built along x by `yaw` about the sensor's vertical axis.
fn turn_about_sensor(scene: &mut Scene, yaw: f64) {
    let (s, c) = m::sin_cos(yaw);
    for p in &mut scene.mesh.verts {
        *p = [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]];
    }
    for a in &mut scene.actors {
        let [x, y, z] = a.bottom_center;
        a.bottom_center = [c * x - s * y, s * x + c * y, z];
        a.yaw = cu_core::angle::wrap_angle(a.yaw + yaw);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn scenes_have_actors_that_do_not_overlap_and_stand_on_the_ground() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let s = build_scene(&mut rng, 1.73, 100.0);
        assert_eq!(s.owner.len(), s.mesh.len());
        assert_eq!(s.mats_len(), s.mesh.len());
        assert!(s.actors.len() > 5, "{}", s.actors.len());
        for a in &s.actors {
            let z = a.bottom_center[2];
            assert!((z + 1.73).abs() < 1.5, "{z}");
            assert!(a.dims.iter().all(|d| *d > 0.2));
        }
    }

    impl Scene {
        fn mats_len(&self) -> usize {
            self.mesh.mats.len()
        }
    }
}
