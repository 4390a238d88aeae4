//! The static street: the ground with its curbs, the frontage (buildings, walls, fences, open
//! lots), poles and trees, and unlabelled clutter on the sidewalks.

use super::builder::{Builder, Footprint};
use super::{
    M_ASPHALT, M_CONCRETE, M_FENCE, M_FOLIAGE, M_GRASS, M_METAL, M_POLE, M_RUBBER, M_TRUNK, M_WALL,
    ROUGH, STATIC,
};
use crate::actors::{self, LM_RUBBER, gauss};
use crate::mesh::MeshBuilder;
use rand::Rng;
use std::f64::consts::FRAC_PI_2;

impl<R: Rng> Builder<'_, R> {
    pub(super) fn add_ground(&mut self, extent: f64, sidewalk_w: f64) {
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

    /// Buildings, walls and open lots on one side (`side` = -1 right, +1 left); returns the
    /// x ranges of open lots.
    pub(super) fn add_frontage(
        &mut self,
        side: f64,
        facade_v: f64,
        extent: f64,
    ) -> Vec<(f64, f64)> {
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

    pub(super) fn add_poles_and_trees(
        &mut self,
        side: f64,
        sidewalk_w: f64,
        extent: f64,
        trees: bool,
    ) {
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

    /// Unlabelled things on the sidewalk (`side` = -1 right, +1 left): parked bicycles
    /// (alone or in a row) and sign posts.
    pub(super) fn add_street_clutter(&mut self, side: f64, sidewalk_w: f64, extent: f64) {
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
