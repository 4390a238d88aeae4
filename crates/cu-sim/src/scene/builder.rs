//! The state of a scene under construction ([`Builder`]): the ground model, footprints for
//! overlap tests, and the queries the street and traffic builders share.

use super::{Actor, Material, RoadLayout, STATIC};
use crate::layout::LayoutObject;
use crate::math as m;
use crate::mesh::{MatId, MeshBuilder};
use rand::Rng;

/// Ground height model: z of the ground (LiDAR frame) without curbs.
#[derive(Debug, Clone)]
pub(super) struct Ground {
    pub(super) z0: f64,
    pub(super) slope_x: f64,
    pub(super) slope_y: f64,
    pub(super) curv: f64,
    pub(super) bumps: Vec<(f64, f64, f64, f64)>, // amplitude, kx, ky, phase
    pub(super) curb: f64,
}

impl Ground {
    fn bump(&self, x: f64, y: f64) -> f64 {
        self.bumps
            .iter()
            .map(|&(a, kx, ky, ph)| a * m::sin(kx * x + ky * y + ph))
            .sum()
    }
    pub(super) fn base(&self, x: f64, y: f64) -> f64 {
        self.z0 + self.slope_x * x + self.slope_y * y + self.curv * x * x + self.bump(x, y)
            - self.bump(0.0, 0.0)
    }
}

/// An oriented rectangle in the ground plane for overlap tests.
#[derive(Debug, Clone, Copy)]
pub(super) struct Footprint {
    pub(super) c: [f64; 2],
    pub(super) half: [f64; 2],
    pub(super) yaw: f64,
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
    pub(super) fn overlaps(&self, o: &Footprint) -> bool {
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

/// A scene under construction: the mesh so far, the footprints taken, the street and its
/// ground.
pub(super) struct Builder<'a, R: Rng> {
    pub(super) rng: &'a mut R,
    pub(super) mesh: MeshBuilder,
    pub(super) owner: Vec<u32>,
    pub(super) materials: Vec<Material>,
    pub(super) actors: Vec<Actor>,
    pub(super) taken: Vec<Footprint>,
    /// Footprints that no static structure may touch (the objects of a real layout).
    pub(super) keep_out: Vec<Footprint>,
    pub(super) ground: Ground,
    pub(super) road: RoadLayout,
    /// How much lower than its box a Car's mesh is built (metres).
    pub(super) car_roof_gap: f64,
}

/// The footprint of an axis-aligned ground rectangle `[x0, x1] x [y0, y1]`.
fn rect_footprint(x0: f64, x1: f64, y0: f64, y1: f64) -> Footprint {
    Footprint {
        c: [(x0 + x1) / 2.0, (y0 + y1) / 2.0],
        half: [(x1 - x0).abs() / 2.0, (y1 - y0).abs() / 2.0],
        yaw: 0.0,
    }
}

/// The keep-out footprint of a layout object (its box grown by 0.3 m).
pub(super) fn layout_footprint(o: &LayoutObject) -> Footprint {
    Footprint {
        c: [o.bottom_center[0], o.bottom_center[1]],
        half: [o.dims[2] / 2.0 + 0.3, o.dims[1] / 2.0 + 0.3],
        yaw: o.yaw,
    }
}

impl<R: Rng> Builder<'_, R> {
    /// True if the ground rectangle `[x0, x1] x [y0, y1]` touches a keep-out footprint.
    pub(super) fn blocked(&self, x0: f64, x1: f64, y0: f64, y1: f64) -> bool {
        let f = rect_footprint(x0, x1, y0, y1);
        self.keep_out.iter().any(|k| k.overlaps(&f))
    }

    pub(super) fn in_cross(&self, x: f64) -> bool {
        self.road.cross.is_some_and(|(xc, cw)| (x - xc).abs() < cw)
    }

    /// True where the ground is raised by a curb (sidewalks and beyond).
    pub(super) fn is_sidewalk(&self, x: f64, y: f64) -> bool {
        (y - self.road.center_y).abs() > self.road.half_width && !self.in_cross(x)
    }

    pub(super) fn ground_z(&self, x: f64, y: f64) -> f64 {
        self.ground.base(x, y)
            + if self.is_sidewalk(x, y) {
                self.ground.curb
            } else {
                0.0
            }
    }

    /// True if `[x0, x1]` overlaps the cross street widened by `margin`.
    pub(super) fn hits_cross(&self, x0: f64, x1: f64, margin: f64) -> bool {
        self.road
            .cross
            .is_some_and(|(xc, cw)| x1 > xc - cw - margin && x0 < xc + cw + margin)
    }

    pub(super) fn push_static(&mut self, m: &MeshBuilder) {
        self.mesh.append_posed(m, 0.0, [0.0; 3], |k| k);
        self.owner.resize(self.mesh.len(), STATIC);
    }

    pub(super) fn new_material(&mut self, albedo: f64, dropout: f64, diffuse_floor: f64) -> MatId {
        self.materials.push(Material {
            albedo,
            dropout,
            range_noise: 0.0,
            diffuse_floor,
        });
        (self.materials.len() - 1) as MatId
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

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
}
