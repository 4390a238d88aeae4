//! The labelled objects of a scene: placing an actor without overlaps, the objects of a real
//! layout, and the parked, moving and crossing traffic of a procedural scene.

use super::builder::{Builder, Footprint, layout_footprint};
use super::{Actor, GLOSSY, M_CLOTH, M_CONCRETE, M_GLASS, M_METAL, M_RUBBER, M_SKIN, ROUGH};
use crate::actors::{
    self, ActorKind, LM_CLOTH, LM_GLASS, LM_METAL, LM_PAINT, LM_RUBBER, LM_SKIN, gauss,
};
use crate::layout::LayoutObject;
use crate::math as m;
use crate::mesh::MeshBuilder;
use rand::Rng;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

/// Darkest vehicle paint albedo.
const PAINT_MIN: f64 = 0.03;
/// Range of vehicle paint albedo above [`PAINT_MIN`].
const PAINT_SPAN: f64 = 0.7;
/// Exponent of the paint distribution `PAINT_MIN + PAINT_SPAN * u^PAINT_EXP`, u uniform.
const PAINT_EXP: f64 = 3.0;

/// The label box of an actor ([`Builder::add_actor`]).
pub(super) enum LabelBox {
    /// This box: bottom centre, `[h, w, l]`.
    Exact([f64; 3], [f64; 3]),
    /// The tight box of the posed mesh, its top raised by `top_margin` metres.
    Tight {
        /// How far the box reaches above the mesh.
        top_margin: f64,
    },
}

impl<R: Rng> Builder<'_, R> {
    /// Places an actor at footprint centre `(x, y)` with heading `yaw` unless it overlaps
    /// another; returns true if placed.
    pub(super) fn try_place(
        &mut self,
        kind: ActorKind,
        x: f64,
        y: f64,
        yaw: f64,
        moving: bool,
    ) -> bool {
        let dims = actors::sample_dims(kind, self.rng);
        let gap = self.roof_gap(kind);
        let local = actors::build_mesh(kind, dims, gap, self.rng);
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
        self.add_actor(
            kind,
            local,
            [x, y, z],
            yaw,
            moving,
            LabelBox::Tight { top_margin: gap },
        );
        self.taken.push(fp);
        true
    }

    /// How much lower than its box an actor of `kind` is built: the scene's car roof gap for
    /// a Car, else 0.
    fn roof_gap(&self, kind: ActorKind) -> f64 {
        if kind == ActorKind::Car {
            self.car_roof_gap
        } else {
            0.0
        }
    }

    /// Poses the local mesh of an actor at `pos` (footprint centre on the ground) with
    /// heading `yaw` and records the actor with the box `label`.
    pub(super) fn add_actor(
        &mut self,
        kind: ActorKind,
        local: MeshBuilder,
        pos: [f64; 3],
        yaw: f64,
        moving: bool,
        label: LabelBox,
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
        let (bottom_center, dims) = match label {
            LabelBox::Exact(bottom_center, dims) => (bottom_center, dims),
            LabelBox::Tight { top_margin } => (
                [x + c * cx - s * cy, y + s * cx + c * cy, z + lo[2]],
                [hi[2] - lo[2] + top_margin, hi[1] - lo[1], hi[0] - lo[0]],
            ),
        };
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
    pub(super) fn place_layout(&mut self, objects: &[LayoutObject]) {
        for o in objects {
            let gap = self.roof_gap(o.kind);
            let local = actors::build_mesh(o.kind, o.dims, gap, self.rng);
            let fp = layout_footprint(o);
            self.add_actor(
                o.kind,
                local,
                o.bottom_center,
                o.yaw,
                false,
                LabelBox::Exact(o.bottom_center, o.dims),
            );
            self.taken.push(fp);
        }
    }

    pub(super) fn vehicle_kind(&mut self) -> ActorKind {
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
}

/// Parked, moving and crossing cars and vans, pedestrians and cyclists of a procedural
/// scene.
pub(super) fn add_procedural_actors<R: Rng>(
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
