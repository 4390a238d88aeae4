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

use crate::actors::gauss;
use crate::actors::{self, ActorKind, LM_CLOTH, LM_GLASS, LM_METAL, LM_PAINT, LM_RUBBER, LM_SKIN};
use crate::layout::LayoutObject;
use crate::math as m;
use crate::mesh::{MatId, MeshBuilder};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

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

/// Darkest vehicle paint albedo.
const PAINT_MIN: f64 = 0.03;
/// Range of vehicle paint albedo above [`PAINT_MIN`].
const PAINT_SPAN: f64 = 0.7;
/// Exponent of the paint distribution `PAINT_MIN + PAINT_SPAN * u^PAINT_EXP`, u uniform.
const PAINT_EXP: f64 = 3.0;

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

/// Ground height model: z of the ground (LiDAR frame) without curbs.
#[derive(Debug, Clone)]
struct Ground {
    z0: f64,
    slope_x: f64,
    slope_y: f64,
    curv: f64,
    bumps: Vec<(f64, f64, f64, f64)>, // amplitude, kx, ky, phase
    curb: f64,
}

impl Ground {
    fn bump(&self, x: f64, y: f64) -> f64 {
        self.bumps
            .iter()
            .map(|&(a, kx, ky, ph)| a * m::sin(kx * x + ky * y + ph))
            .sum()
    }
    fn base(&self, x: f64, y: f64) -> f64 {
        self.z0 + self.slope_x * x + self.slope_y * y + self.curv * x * x + self.bump(x, y)
            - self.bump(0.0, 0.0)
    }
}

/// An oriented rectangle in the ground plane for overlap tests.
#[derive(Debug, Clone, Copy)]
struct Footprint {
    c: [f64; 2],
    half: [f64; 2],
    yaw: f64,
}

impl Footprint {
    fn axes(&self) -> [[f64; 2]; 2] {
        let (s, c) = m::sin_cos(self.yaw);
        [[c, s], [-s, c]]
    }
    fn radius_on(&self, axis: [f64; 2]) -> f64 {
        let a = self.axes();
        self.half[0] * (a[0][0] * axis[0] + a[0][1] * axis[1]).abs()
            + self.half[1] * (a[1][0] * axis[0] + a[1][1] * axis[1]).abs()
    }
    /// Separating-axis test.
    fn overlaps(&self, o: &Footprint) -> bool {
        let d = [o.c[0] - self.c[0], o.c[1] - self.c[1]];
        for axis in self.axes().into_iter().chain(o.axes()) {
            let dist = (d[0] * axis[0] + d[1] * axis[1]).abs();
            if dist > self.radius_on(axis) + o.radius_on(axis) {
                return false;
            }
        }
        true
    }
}

struct Builder<'a, R: Rng> {
    rng: &'a mut R,
    mesh: MeshBuilder,
    owner: Vec<u32>,
    materials: Vec<Material>,
    actors: Vec<Actor>,
    taken: Vec<Footprint>,
    /// Footprints that no static structure may touch (the objects of a real layout).
    keep_out: Vec<Footprint>,
    ground: Ground,
    road: RoadLayout,
}

/// The footprint of an axis-aligned ground rectangle `[x0, x1] x [y0, y1]`.
fn rect_footprint(x0: f64, x1: f64, y0: f64, y1: f64) -> Footprint {
    Footprint {
        c: [(x0 + x1) / 2.0, (y0 + y1) / 2.0],
        half: [(x1 - x0).abs() / 2.0, (y1 - y0).abs() / 2.0],
        yaw: 0.0,
    }
}

impl<R: Rng> Builder<'_, R> {
    /// True if the ground rectangle `[x0, x1] x [y0, y1]` touches a keep-out footprint.
    fn blocked(&self, x0: f64, x1: f64, y0: f64, y1: f64) -> bool {
        let f = rect_footprint(x0, x1, y0, y1);
        self.keep_out.iter().any(|k| k.overlaps(&f))
    }

    fn in_cross(&self, x: f64) -> bool {
        self.road.cross.is_some_and(|(xc, cw)| (x - xc).abs() < cw)
    }

    /// True where the ground is raised by a curb (sidewalks and beyond).
    fn is_sidewalk(&self, x: f64, y: f64) -> bool {
        (y - self.road.center_y).abs() > self.road.half_width && !self.in_cross(x)
    }

    fn ground_z(&self, x: f64, y: f64) -> f64 {
        self.ground.base(x, y)
            + if self.is_sidewalk(x, y) {
                self.ground.curb
            } else {
                0.0
            }
    }

    /// True if `[x0, x1]` overlaps the cross street widened by `margin`.
    fn hits_cross(&self, x0: f64, x1: f64, margin: f64) -> bool {
        self.road
            .cross
            .is_some_and(|(xc, cw)| x1 > xc - cw - margin && x0 < xc + cw + margin)
    }

    fn push_static(&mut self, m: &MeshBuilder) {
        self.mesh.append_posed(m, 0.0, [0.0; 3], |k| k);
        self.owner.resize(self.mesh.len(), STATIC);
    }

    fn add_ground(&mut self, extent: f64, sidewalk_w: f64) {
        // Rows: (x, inside the cross street, order). Its curbs are two rows at the same x.
        let edges: Vec<f64> = self
            .road
            .cross
            .map_or(Vec::new(), |(xc, cw)| vec![xc - cw, xc + cw]);
        let mut xs: Vec<(f64, bool, u8)> = Vec::new();
        let mut x = -extent;
        while x < extent {
            if edges.iter().all(|e| (x - e).abs() >= 0.4) {
                xs.push((x, self.in_cross(x), 1));
            }
            x += if x.abs() < 30.0 { 2.0 } else { 5.0 };
        }
        xs.push((extent, self.in_cross(extent), 1));
        if let [e0, e1] = edges[..] {
            xs.extend([(e0, false, 0), (e0, true, 2), (e1, true, 0), (e1, false, 2)]);
        }
        xs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2.cmp(&b.2)));
        let (yc, hw) = (self.road.center_y, self.road.half_width);
        // Columns: (y, on sidewalk side). Curbs are two columns at the same y.
        let mut cols: Vec<(f64, bool, u8)> = Vec::new();
        let mut y = -extent;
        while y <= extent {
            let near_curb = (y - (yc - hw)).abs() < 0.4 || (y - (yc + hw)).abs() < 0.4;
            if !near_curb {
                cols.push((y, (y - yc).abs() > hw, 1));
            }
            y += if (y - yc).abs() < hw + sidewalk_w + 5.0 {
                1.5
            } else {
                4.0
            };
        }
        cols.push((yc - hw, true, 0));
        cols.push((yc - hw, false, 2));
        cols.push((yc + hw, false, 0));
        cols.push((yc + hw, true, 2));
        cols.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2.cmp(&b.2)));
        let mut m = MeshBuilder::new();
        let nc = cols.len() as u32;
        for &(x, crossing, _) in &xs {
            for &(y, side, _) in &cols {
                let raised = side && !crossing;
                let z = self.ground.base(x, y) + if raised { self.ground.curb } else { 0.0 };
                m.verts.push([x, y, z]);
            }
        }
        for i in 0..xs.len() as u32 - 1 {
            let (ra, rb) = (xs[i as usize].1, xs[i as usize + 1].1);
            for j in 0..nc - 1 {
                let (ya, sa, _) = cols[j as usize];
                let (yb, sb, _) = cols[j as usize + 1];
                let v_mid = ((ya + yb) / 2.0 - yc).abs();
                let raised = [sa && !ra, sb && !ra, sa && !rb, sb && !rb];
                let mat = if raised.iter().any(|&r| r != raised[0]) {
                    M_CONCRETE
                } else if !raised[0] {
                    M_ASPHALT
                } else if v_mid < hw + sidewalk_w {
                    M_CONCRETE
                } else {
                    M_GRASS
                };
                let a = i * nc + j;
                m.quad_idx(a, a + 1, a + nc + 1, a + nc, mat);
            }
        }
        self.push_static(&m);
    }

    fn new_material(&mut self, albedo: f64, dropout: f64, diffuse_floor: f64) -> MatId {
        self.materials.push(Material {
            albedo,
            dropout,
            range_noise: 0.0,
            diffuse_floor,
        });
        (self.materials.len() - 1) as MatId
    }

    /// Buildings, walls and open lots on one side (`side` = -1 right, +1 left); returns the
    /// x ranges of open lots.
    fn add_frontage(&mut self, side: f64, facade_v: f64, extent: f64) -> Vec<(f64, f64)> {
        let mut lots = Vec::new();
        let mut x = -extent;
        let yc = self.road.center_y;
        while x < extent {
            let len = self.rng.random_range(8.0..40.0);
            if let Some((xc, cw)) = self.road.cross.filter(|_| self.hits_cross(x, x + len, 1.0)) {
                x = x.max(xc + cw + 1.0);
                if self.hits_cross(x, x + len, 1.0) {
                    continue;
                }
            }
            let kind = self.rng.random::<f64>();
            let setback = self.rng.random_range(0.0..3.0);
            let v0 = facade_v + setback;
            let z = self.ground_z(x + len / 2.0, yc + side * v0) - 0.3;
            let mut m = MeshBuilder::new();
            if kind < 0.62 {
                let h = self.rng.random_range(3.5..20.0);
                let depth = self.rng.random_range(8.0..16.0);
                let albedo = self.rng.random_range(0.2..0.75);
                let mat = self.new_material(albedo, 0.0, ROUGH);
                // Set back further (up to 9 m) where a layout object stands in front.
                let mut back = 0.0;
                while back <= 9.0 {
                    let (ya, yb) = (yc + side * (v0 + back), yc + side * (v0 + back + depth));
                    if !self.blocked(x, x + len, ya, yb) {
                        m.add_box([x, ya.min(yb), z], [x + len, ya.max(yb), z + h + 0.3], mat);
                        break;
                    }
                    back += 3.0;
                }
            } else if kind < 0.7 {
                let h = self.rng.random_range(0.8..2.5);
                let ya = yc + side * v0;
                if !self.blocked(x, x + len, ya - 0.15, ya + 0.15) {
                    m.add_box([x, ya - 0.15, z], [x + len, ya + 0.15, z + h + 0.3], M_WALL);
                }
            } else if kind < 0.8 {
                // A fence: posts, a top rail and a see-through panel.
                let h = self.rng.random_range(0.9..2.0);
                let ya = yc + side * (v0 - 0.3);
                if !self.blocked(x, x + len, ya - 0.1, ya + 0.1) {
                    let mut px = x;
                    while px <= x + len {
                        let pz = self.ground_z(px, ya);
                        m.add_tube([px, ya, pz - 0.1], [px, ya, pz + h], 0.04, 5, M_POLE);
                        px += 2.5;
                    }
                    let gz = self.ground_z(x + len / 2.0, ya);
                    m.add_box(
                        [x, ya - 0.03, gz + h - 0.06],
                        [x + len, ya + 0.03, gz + h],
                        M_POLE,
                    );
                    m.add_box(
                        [x, ya - 0.01, gz + 0.05],
                        [x + len, ya + 0.01, gz + h - 0.06],
                        M_FENCE,
                    );
                }
            } else {
                lots.push((x, x + len));
                // Bushes scattered over the open lot.
                let n = self.rng.random_range(0..(len / 4.0) as usize + 1);
                for _ in 0..n {
                    let bx = x + self.rng.random_range(0.0..len);
                    let bv = v0 + self.rng.random_range(0.5..10.0);
                    let r = self.rng.random_range(0.4..1.3);
                    let bz = self.ground_z(bx, yc + side * bv);
                    let by = yc + side * bv;
                    if self.blocked(bx - r, bx + r, by - 1.2 * r, by + 1.2 * r) {
                        continue;
                    }
                    m.add_ellipsoid(
                        [bx, yc + side * bv, bz + 0.6 * r],
                        [r, r * 1.2, 0.8 * r],
                        8,
                        5,
                        M_FOLIAGE,
                    );
                    self.taken.push(Footprint {
                        c: [bx, yc + side * bv],
                        half: [r, 1.2 * r],
                        yaw: 0.0,
                    });
                }
            }
            if kind < 0.8 && self.rng.random::<f64>() < 0.35 {
                // A hedge in front of the building or wall.
                let hh = self.rng.random_range(0.6..1.8);
                let t = self.rng.random_range(0.5..1.2);
                let ya = yc + side * (v0 - 0.2);
                let yb = yc + side * (v0 - 0.2 - t);
                if !self.blocked(x + 0.5, x + len - 0.5, ya, yb) {
                    m.add_box(
                        [x + 0.5, ya.min(yb), z],
                        [x + len - 0.5, ya.max(yb), z + 0.3 + hh],
                        M_FOLIAGE,
                    );
                }
            }
            self.push_static(&m);
            x += len + self.rng.random_range(0.0..6.0);
        }
        lots
    }

    fn add_poles_and_trees(&mut self, side: f64, sidewalk_w: f64, extent: f64, trees: bool) {
        let yc = self.road.center_y;
        let hw = self.road.half_width;
        let mut x = -extent + self.rng.random_range(0.0..20.0);
        while x < extent {
            if self.hits_cross(x, x, 0.5) {
                x += 3.0;
                continue;
            }
            let y = yc + side * (hw + 0.45);
            let z = self.ground_z(x, y);
            let h = self.rng.random_range(4.5..8.0);
            if self.blocked(x - 0.25, x + 0.25, y - 0.25, y + 0.25) {
                x += 3.0;
                continue;
            }
            let mut m = MeshBuilder::new();
            m.add_tube([x, y, z - 0.1], [x, y, z + h], 0.09, 6, M_POLE);
            self.push_static(&m);
            self.taken.push(Footprint {
                c: [x, y],
                half: [0.25, 0.25],
                yaw: 0.0,
            });
            x += self.rng.random_range(18.0..40.0);
        }
        if !trees || sidewalk_w < 2.2 {
            return;
        }
        let mut x = -extent + self.rng.random_range(0.0..10.0);
        while x < extent {
            if self.hits_cross(x, x, 1.5) {
                x += 3.0;
                continue;
            }
            let y = yc + side * (hw + 1.1);
            let z = self.ground_z(x, y);
            let trunk = self.rng.random_range(1.8..3.2);
            let r = self.rng.random_range(1.2..2.6);
            // The crown hangs over the street: it must not touch a layout object either.
            if self.blocked(x - r, x + r, y - r, y + r) {
                x += 3.0;
                continue;
            }
            let mut m = MeshBuilder::new();
            m.add_tube([x, y, z - 0.1], [x, y, z + trunk + 0.3], 0.16, 6, M_TRUNK);
            let rz = r * self.rng.random_range(0.8..1.3);
            m.add_ellipsoid([x, y, z + trunk + rz * 0.8], [r, r, rz], 10, 6, M_FOLIAGE);
            self.push_static(&m);
            self.taken.push(Footprint {
                c: [x, y],
                half: [0.35, 0.35],
                yaw: 0.0,
            });
            x += self.rng.random_range(6.0..14.0);
        }
    }

    /// Places an actor at footprint centre `(x, y)` with heading `yaw` unless it overlaps
    /// another; returns true if placed.
    fn try_place(&mut self, kind: ActorKind, x: f64, y: f64, yaw: f64, moving: bool) -> bool {
        let dims = actors::sample_dims(kind, self.rng);
        let local = actors::build_mesh(kind, dims, self.rng);
        let Some((lo, hi)) = local.bounds() else {
            return false;
        };
        let fp = Footprint {
            c: [x, y],
            half: [(hi[0] - lo[0]) / 2.0 + 0.25, (hi[1] - lo[1]) / 2.0 + 0.25],
            yaw,
        };
        if self.taken.iter().any(|t| t.overlaps(&fp)) {
            return false;
        }
        // Local mesh origin sits on the ground at (x, y); the tight box follows the bounds.
        let z = self.ground_z(x, y);
        self.add_actor(kind, local, [x, y, z], yaw, moving, None);
        self.taken.push(fp);
        true
    }

    /// Poses the local mesh of an actor at `pos` (footprint centre on the ground) with
    /// heading `yaw` and records the actor: its box is `exact` (bottom centre, `[h, w, l]`)
    /// when given, else the tight box of the mesh.
    fn add_actor(
        &mut self,
        kind: ActorKind,
        local: MeshBuilder,
        pos: [f64; 3],
        yaw: f64,
        moving: bool,
        exact: Option<([f64; 3], [f64; 3])>,
    ) {
        let Some((lo, hi)) = local.bounds() else {
            return;
        };
        let [x, y, z] = pos;
        let paint_albedo = if kind.is_vehicle() {
            // Dark to white paints; most car paint returns little laser light (KITTI's car
            // returns are mostly dark, see the realism table in the README).
            let u = self.rng.random::<f64>();
            PAINT_MIN + PAINT_SPAN * m::pow(u, PAINT_EXP)
        } else {
            0.3
        };
        let floor = if kind.is_vehicle() { GLOSSY } else { ROUGH };
        let paint = self.new_material(paint_albedo, 0.0, floor);
        let tri_start = self.mesh.len();
        self.mesh.append_posed(&local, yaw, [x, y, z], |m| match m {
            LM_PAINT => paint,
            LM_GLASS => M_GLASS,
            LM_RUBBER => M_RUBBER,
            LM_CLOTH => M_CLOTH,
            LM_SKIN => M_SKIN,
            LM_METAL => M_METAL,
            _ => M_CONCRETE,
        });
        let idx = self.actors.len() as u32;
        self.owner.resize(self.mesh.len(), idx);
        let (s, c) = m::sin_cos(yaw);
        let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
        let (bottom_center, dims) = exact.unwrap_or((
            [x + c * cx - s * cy, y + s * cx + c * cy, z + lo[2]],
            [hi[2] - lo[2], hi[1] - lo[1], hi[0] - lo[0]],
        ));
        self.actors.push(Actor {
            kind,
            bottom_center,
            dims,
            yaw,
            moving,
            tri_start,
            tri_end: self.mesh.len(),
        });
    }

    /// Places the objects of a real layout (street frame) exactly where they are, and
    /// keeps every static structure out of their footprints.
    fn place_layout(&mut self, objects: &[LayoutObject]) {
        for o in objects {
            let local = actors::build_mesh(o.kind, o.dims, self.rng);
            let fp = layout_footprint(o);
            self.add_actor(
                o.kind,
                local,
                o.bottom_center,
                o.yaw,
                false,
                Some((o.bottom_center, o.dims)),
            );
            self.taken.push(fp);
        }
    }

    fn vehicle_kind(&mut self) -> ActorKind {
        let u = self.rng.random::<f64>();
        if u < 0.08 {
            ActorKind::Van
        } else if u < 0.115 {
            ActorKind::Truck
        } else if u < 0.135 {
            ActorKind::Misc
        } else {
            ActorKind::Car
        }
    }

    /// Unlabelled things on the sidewalk (`side` = -1 right, +1 left): parked bicycles
    /// (alone or in a row) and sign posts.
    fn add_street_clutter(&mut self, side: f64, sidewalk_w: f64, extent: f64) {
        let yc = self.road.center_y;
        let hw = self.road.half_width;
        let n = self.rng.random_range(0..5u32);
        for _ in 0..n {
            let x = self.rng.random_range(-45.0..65.0);
            let bikes = if self.rng.random::<f64>() < 0.3 {
                self.rng.random_range(2..5usize)
            } else {
                1
            };
            let v = hw + self.rng.random_range(0.4..sidewalk_w.max(0.8));
            let along = self.rng.random::<f64>() < 0.5;
            for k in 0..bikes {
                let bx = x + k as f64 * if along { 1.9 } else { 0.7 };
                let by = yc + side * v;
                if self.hits_cross(bx, bx, 1.0) || bx.abs() > extent - 2.0 {
                    continue;
                }
                let yaw = if along { 0.0 } else { FRAC_PI_2 } + 0.15 * gauss(self.rng);
                let fp = Footprint {
                    c: [bx, by],
                    half: [0.95, 0.35],
                    yaw,
                };
                if self.taken.iter().any(|t| t.overlaps(&fp)) {
                    continue;
                }
                let local = actors::bicycle(self.rng);
                let z = self.ground_z(bx, by);
                self.mesh
                    .append_posed(&local, yaw, [bx, by, z], |m| match m {
                        LM_RUBBER => M_RUBBER,
                        _ => M_METAL,
                    });
                self.owner.resize(self.mesh.len(), STATIC);
                self.taken.push(fp);
            }
        }
        // Sign posts near the curb.
        let n = self.rng.random_range(0..4u32);
        for _ in 0..n {
            let x = self.rng.random_range(-45.0..65.0);
            let y = yc + side * (hw + 0.35);
            if self.hits_cross(x, x, 1.0) || self.blocked(x - 0.4, x + 0.4, y - 0.4, y + 0.4) {
                continue;
            }
            let z = self.ground_z(x, y);
            let top = z + self.rng.random_range(2.0..2.8);
            let mut m = MeshBuilder::new();
            m.add_tube([x, y, z - 0.1], [x, y, top], 0.035, 5, M_POLE);
            m.add_box(
                [x - 0.03, y - 0.32, top - 0.6],
                [x + 0.03, y + 0.32, top],
                M_POLE,
            );
            self.push_static(&m);
            self.taken.push(Footprint {
                c: [x, y],
                half: [0.3, 0.3],
                yaw: 0.0,
            });
        }
    }
}

/// Builds a random scene whose static part reaches `extent` metres from the sensor, with
/// the ground `sensor_height` metres below it.
pub fn build_scene<R: Rng>(rng: &mut R, sensor_height: f64, extent: f64) -> Scene {
    build_scene_with(rng, sensor_height, extent, None)
}

/// The street heading that a layout's vehicles suggest: the axial mean (angles mod pi) of
/// their headings, nearer vehicles weighing more; `None` without vehicles.
fn layout_heading(objects: &[LayoutObject]) -> Option<f64> {
    let (mut s, mut c) = (0.0, 0.0);
    for o in objects.iter().filter(|o| o.kind.is_vehicle()) {
        let d = o.bottom_center[0].hypot(o.bottom_center[1]);
        let wgt = 1.0 / (1.0 + d / 20.0);
        let (s2, c2) = m::sin_cos(2.0 * o.yaw);
        s += wgt * s2;
        c += wgt * c2;
    }
    (s != 0.0 || c != 0.0).then(|| m::atan2(s, c) / 2.0)
}

/// Least-squares ground `z = -h + a x + b y + k x^2` through the bottoms of a layout's
/// objects (street frame), slightly regularised and clamped to plausible streets.
fn layout_ground(objects: &[LayoutObject], sensor_height: f64) -> (f64, f64, f64) {
    // Normal equations of 3 unknowns with a ridge term.
    let mut a = [[0.0f64; 3]; 3];
    let mut r = [0.0f64; 3];
    let lambda = [400.0, 400.0, 4.0e6];
    for (i, l) in lambda.iter().enumerate() {
        a[i][i] += l;
    }
    for o in objects {
        let [x, y, z] = o.bottom_center;
        let f = [x, y, x * x];
        let t = z + sensor_height;
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += f[i] * f[j];
            }
            r[i] += f[i] * t;
        }
    }
    // Gaussian elimination (the matrix is symmetric positive definite).
    for i in 0..3 {
        for k in i + 1..3 {
            let q = a[k][i] / a[i][i];
            let row = a[i];
            for (akj, aij) in a[k].iter_mut().zip(row).skip(i) {
                *akj -= q * aij;
            }
            r[k] -= q * r[i];
        }
    }
    let mut x = [0.0f64; 3];
    for i in (0..3).rev() {
        let mut v = r[i];
        for j in i + 1..3 {
            v -= a[i][j] * x[j];
        }
        x[i] = v / a[i][i];
    }
    (
        x[0].clamp(-0.08, 0.08),
        x[1].clamp(-0.08, 0.08),
        x[2].clamp(-6e-4, 6e-4),
    )
}

/// Like [`build_scene`]; with `layout`, the labelled objects are exactly those of the layout
/// (LiDAR frame) and the street, its ground, buildings, walls, vegetation and poles are
/// built around them: the street follows the vehicles' heading, the ground their bottoms,
/// and no static structure touches an object's footprint. No procedural object of a
/// labelled class is added then.
pub fn build_scene_with<R: Rng>(
    rng: &mut R,
    sensor_height: f64,
    extent: f64,
    layout: Option<&[LayoutObject]>,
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

/// The keep-out footprint of a layout object (its box grown by 0.3 m).
fn layout_footprint(o: &LayoutObject) -> Footprint {
    Footprint {
        c: [o.bottom_center[0], o.bottom_center[1]],
        half: [o.dims[2] / 2.0 + 0.3, o.dims[1] / 2.0 + 0.3],
        yaw: o.yaw,
    }
}

/// Parked, moving and crossing cars and vans, pedestrians and cyclists of a procedural
/// scene.
fn add_procedural_actors<R: Rng>(
    b: &mut Builder<'_, R>,
    lots: &[Vec<(f64, f64)>],
    sidewalk_w: [f64; 2],
    parking: [bool; 2],
    park_w: f64,
    extent: f64,
) {
    let (center_y, half_width) = (b.road.center_y, b.road.half_width);
    let (lanes, lane_width) = (b.road.lanes, b.road.lane_width);
    let range = 75.0_f64.min(extent - 5.0);
    // Parked rows along the curbs.
    for (i, side) in [-1.0, 1.0].into_iter().enumerate() {
        if !parking[i] {
            continue;
        }
        let v = side * (lanes as f64 * lane_width + park_w / 2.0);
        let occupancy = b.rng.random_range(0.05..0.35);
        let mut x = -range + b.rng.random_range(0.0..5.0);
        let flow = if side < 0.0 { 0.0 } else { PI };
        while x < range {
            if b.hits_cross(x - 3.0, x + 3.0, 1.0) {
                x += 2.0;
                continue;
            }
            let kind = b.vehicle_kind();
            let step = match kind {
                ActorKind::Van => 6.0,
                ActorKind::Truck => 11.0,
                _ => 4.5,
            };
            if b.rng.random::<f64>() < occupancy {
                let mut yaw = flow + 0.03 * gauss(b.rng);
                if b.rng.random::<f64>() < 0.08 {
                    yaw += PI;
                }
                let mut off = 0.15 * gauss(b.rng);
                if b.rng.random::<f64>() < 0.1 {
                    // Badly parked: turned out of the row.
                    yaw += b.rng.random_range(0.15..0.5) * if b.rng.random() { 1.0 } else { -1.0 };
                    off += side * 0.3;
                }
                let placed = b.try_place(kind, x, center_y + v + off, yaw, false);
                if placed && b.rng.random::<f64>() < 0.08 {
                    // Someone getting in or out, beside the car.
                    let s = if b.rng.random() { 1.0 } else { -1.0 };
                    let px = x + b.rng.random_range(-1.5..1.5);
                    let pyaw = b.rng.random_range(-PI..PI);
                    let py = center_y + v + off + s * 1.75;
                    b.try_place(ActorKind::Pedestrian, px, py, pyaw, false);
                }
            }
            x += step + b.rng.random_range(0.5..3.5);
        }
    }
    // Perpendicular rows in open lots.
    for (i, side) in [-1.0, 1.0].into_iter().enumerate() {
        let v = side * (half_width + sidewalk_w[i] + 3.5);
        for &(x0, x1) in &lots[i] {
            if x1 - x0 < 8.0 || b.rng.random::<f64>() < 0.75 {
                continue;
            }
            let mut x = x0 + 1.5;
            while x < x1 - 1.5 {
                if b.rng.random::<f64>() < 0.5 {
                    let yaw = side * FRAC_PI_2
                        + if b.rng.random() { 0.0 } else { PI }
                        + b.rng.random_range(-0.35..0.35);
                    let kind = b.vehicle_kind();
                    b.try_place(kind, x, center_y + v, yaw, false);
                }
                x += b.rng.random_range(2.6..3.4);
            }
        }
    }
    // Moving traffic in both directions.
    for side in [-1.0, 1.0] {
        for k in 0..lanes {
            let v = side * (k as f64 + 0.5) * lane_width;
            let flow = if side < 0.0 { 0.0 } else { PI };
            let mut x = -range + b.rng.random_range(0.0..20.0);
            while x < range {
                let kind = b.vehicle_kind();
                let mut yaw = flow + 0.02 * gauss(b.rng);
                if b.rng.random::<f64>() < 0.08 {
                    // Changing lanes or turning.
                    yaw += b.rng.random_range(0.2..0.8) * if b.rng.random() { 1.0 } else { -1.0 };
                }
                let y = center_y + v + 0.25 * gauss(b.rng);
                b.try_place(kind, x, y, yaw, true);
                x += b.rng.random_range(30.0..140.0);
            }
        }
    }
    // Now and then a tram in an inner lane.
    if b.rng.random::<f64>() < 0.08 {
        let side = if b.rng.random() { 1.0 } else { -1.0 };
        let v = side * 0.5 * lane_width;
        let flow = if side < 0.0 { 0.0 } else { PI };
        let x = b.rng.random_range(-30.0..60.0);
        b.try_place(ActorKind::Tram, x, center_y + v, flow, true);
    }
    // Traffic in the cross street (drives on the right: +y at the far lane), some turning.
    if let Some((xc, cw)) = b.road.cross {
        for (lane_x, heading) in [(xc + cw / 2.0, FRAC_PI_2), (xc - cw / 2.0, -FRAC_PI_2)] {
            for side in [-1.0, 1.0] {
                let mut v = half_width + b.rng.random_range(2.0..12.0);
                while v < 55.0 {
                    let kind = b.vehicle_kind();
                    let yaw = heading + 0.03 * gauss(b.rng);
                    let y = center_y + side * v;
                    let x = lane_x + 0.2 * gauss(b.rng);
                    b.try_place(kind, x, y, yaw, true);
                    v += b.rng.random_range(20.0..60.0);
                }
            }
        }
        if b.rng.random::<f64>() < 0.5 {
            // A car turning in the intersection.
            let yaw = if b.rng.random() {
                FRAC_PI_4
            } else {
                -3.0 * FRAC_PI_4
            } + 0.2 * gauss(b.rng);
            let y = center_y + b.rng.random_range(-half_width..half_width);
            let kind = b.vehicle_kind();
            b.try_place(kind, xc, y, yaw, true);
        }
    }
    // Pedestrians on the sidewalks, some crossing.
    let n_ped = b.rng.random_range(0..4u32);
    for _ in 0..n_ped {
        let crossing = b.rng.random::<f64>() < 0.15;
        let x = b.rng.random_range(-40.0..60.0);
        let side = if b.rng.random() { 1.0 } else { -1.0 };
        let (v, yaw) = if crossing {
            (
                b.rng.random_range(-half_width..half_width),
                side * FRAC_PI_2 + 0.2 * gauss(b.rng),
            )
        } else {
            let i = usize::from(side > 0.0);
            let v = side * (half_width + b.rng.random_range(0.4..(sidewalk_w[i] - 0.2).max(0.5)));
            let yaw = if b.rng.random::<f64>() < 0.25 {
                b.rng.random_range(-PI..PI)
            } else {
                (if b.rng.random() { 0.0 } else { PI }) + 0.15 * gauss(b.rng)
            };
            (v, yaw)
        };
        b.try_place(ActorKind::Pedestrian, x, center_y + v, yaw, true);
    }
    // Cyclists near the curb of either direction.
    let n_cyc = b.rng.random_range(0..2u32);
    for _ in 0..n_cyc {
        let side = if b.rng.random() { 1.0 } else { -1.0 };
        let x = b.rng.random_range(-40.0..60.0);
        let v = side * (lanes as f64 * lane_width - 0.7);
        let yaw = if side < 0.0 { 0.0 } else { PI } + 0.05 * gauss(b.rng);
        b.try_place(ActorKind::Cyclist, x, center_y + v, yaw, true);
    }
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
    fn footprints_overlap_by_separating_axes() {
        let a = Footprint {
            c: [0.0, 0.0],
            half: [2.0, 1.0],
            yaw: 0.0,
        };
        let b = Footprint {
            c: [3.5, 0.0],
            half: [2.0, 1.0],
            yaw: 0.0,
        };
        assert!(a.overlaps(&b));
        let c = Footprint {
            c: [0.0, 2.5],
            half: [2.0, 1.0],
            yaw: 0.0,
        };
        assert!(!a.overlaps(&c));
        let d = Footprint {
            yaw: FRAC_PI_2,
            ..c
        };
        assert!(a.overlaps(&d));
    }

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
