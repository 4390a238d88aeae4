//! A small triangle-soup builder for the scene's meshes (LiDAR frame: x forward, y left,
//! z up, metres), with a material per triangle.
//!
//! Meshes are built from a few primitives (boxes, convex profiles extruded along y, tubes
//! between two points, low-poly ellipsoids). Triangle orientation is irrelevant: the
//! reflectance model uses `|cos|` of the incidence angle.

use crate::math as m;

/// Index of a [`crate::scene::Material`] in a frame's material table.
pub type MatId = u16;

/// A triangle soup: vertices, triangles and one material per triangle.
#[derive(Debug, Clone, Default)]
pub struct MeshBuilder {
    /// Vertices, metres.
    pub verts: Vec<[f64; 3]>,
    /// Triangles as vertex indices.
    pub tris: Vec<[u32; 3]>,
    /// Material of each triangle.
    pub mats: Vec<MatId>,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Unit normal of a triangle (zero vector for a degenerate one).
pub fn triangle_normal(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let n = cross(sub(b, a), sub(c, a));
    let len = norm(n);
    if len > 0.0 {
        [n[0] / len, n[1] / len, n[2] / len]
    } else {
        [0.0; 3]
    }
}

impl MeshBuilder {
    /// An empty mesh.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// True if the mesh has no triangle.
    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }

    fn vert(&mut self, p: [f64; 3]) -> u32 {
        self.verts.push(p);
        (self.verts.len() - 1) as u32
    }

    /// Adds a triangle by vertex indices.
    pub fn tri_idx(&mut self, a: u32, b: u32, c: u32, mat: MatId) {
        self.tris.push([a, b, c]);
        self.mats.push(mat);
    }

    /// Adds a quad `a b c d` (in order around its boundary) as two triangles.
    pub fn quad_idx(&mut self, a: u32, b: u32, c: u32, d: u32, mat: MatId) {
        self.tri_idx(a, b, c, mat);
        self.tri_idx(a, c, d, mat);
    }

    /// Adds an axis-aligned box `[min, max]`.
    pub fn add_box(&mut self, min: [f64; 3], max: [f64; 3], mat: MatId) {
        let mut v = [0u32; 8];
        for (k, slot) in v.iter_mut().enumerate() {
            let p = [
                if k & 1 == 0 { min[0] } else { max[0] },
                if k & 2 == 0 { min[1] } else { max[1] },
                if k & 4 == 0 { min[2] } else { max[2] },
            ];
            *slot = self.vert(p);
        }
        // -x, +x, -y, +y, -z, +z faces.
        self.quad_idx(v[0], v[2], v[6], v[4], mat);
        self.quad_idx(v[1], v[3], v[7], v[5], mat);
        self.quad_idx(v[0], v[1], v[5], v[4], mat);
        self.quad_idx(v[2], v[3], v[7], v[6], mat);
        self.quad_idx(v[0], v[1], v[3], v[2], mat);
        self.quad_idx(v[4], v[5], v[7], v[6], mat);
    }

    /// Extrudes a convex polygon given in the x-z plane (`profile` as `(x, z)` pairs, in
    /// order around it) along y from `y0` to `y1`. `edge_mats[i]` is the material of the
    /// face between profile points `i` and `i + 1`; `cap_mat` that of the two y caps.
    pub fn add_profile_y(
        &mut self,
        profile: &[[f64; 2]],
        y0: f64,
        y1: f64,
        edge_mats: &[MatId],
        cap_mat: MatId,
    ) {
        let n = profile.len();
        if n < 3 {
            return;
        }
        let base = self.verts.len() as u32;
        for p in profile {
            self.verts.push([p[0], y0, p[1]]);
        }
        for p in profile {
            self.verts.push([p[0], y1, p[1]]);
        }
        let nn = n as u32;
        for i in 1..nn - 1 {
            self.tri_idx(base, base + i, base + i + 1, cap_mat);
            self.tri_idx(base + nn, base + nn + i, base + nn + i + 1, cap_mat);
        }
        for i in 0..nn {
            let j = (i + 1) % nn;
            let mat = edge_mats.get(i as usize).copied().unwrap_or(cap_mat);
            self.quad_idx(base + i, base + j, base + nn + j, base + nn + i, mat);
        }
    }

    /// A closed prism of `sides` sides and radius `r` around the segment `p0 -> p1`.
    pub fn add_tube(&mut self, p0: [f64; 3], p1: [f64; 3], r: f64, sides: usize, mat: MatId) {
        let axis = sub(p1, p0);
        let len = norm(axis);
        if len <= 0.0 || sides < 3 {
            return;
        }
        let d = [axis[0] / len, axis[1] / len, axis[2] / len];
        // Any vector not parallel to d gives the first perpendicular.
        let helper = if d[2].abs() < 0.9 {
            [0.0, 0.0, 1.0]
        } else {
            [1.0, 0.0, 0.0]
        };
        let u0 = cross(d, helper);
        let un = norm(u0);
        let u = [u0[0] / un, u0[1] / un, u0[2] / un];
        let v = cross(d, u);
        let base = self.verts.len() as u32;
        for end in [p0, p1] {
            for k in 0..sides {
                let a = std::f64::consts::TAU * k as f64 / sides as f64;
                let (s, c) = m::sin_cos(a);
                self.verts.push([
                    end[0] + r * (c * u[0] + s * v[0]),
                    end[1] + r * (c * u[1] + s * v[1]),
                    end[2] + r * (c * u[2] + s * v[2]),
                ]);
            }
        }
        let n = sides as u32;
        for k in 0..n {
            let j = (k + 1) % n;
            self.quad_idx(base + k, base + j, base + n + j, base + n + k, mat);
        }
        for k in 1..n - 1 {
            self.tri_idx(base, base + k, base + k + 1, mat);
            self.tri_idx(base + n, base + n + k, base + n + k + 1, mat);
        }
    }

    /// A low-poly ellipsoid (UV sphere with `n_lon` meridians and `n_lat` parallels).
    pub fn add_ellipsoid(
        &mut self,
        c: [f64; 3],
        radii: [f64; 3],
        n_lon: usize,
        n_lat: usize,
        mat: MatId,
    ) {
        if n_lon < 3 || n_lat < 2 {
            return;
        }
        let top = self.vert([c[0], c[1], c[2] + radii[2]]);
        let bottom = self.vert([c[0], c[1], c[2] - radii[2]]);
        let ring0 = self.verts.len() as u32;
        for i in 1..n_lat {
            let th = std::f64::consts::PI * i as f64 / n_lat as f64;
            let (st, ct) = m::sin_cos(th);
            for k in 0..n_lon {
                let ph = std::f64::consts::TAU * k as f64 / n_lon as f64;
                let (sp, cp) = m::sin_cos(ph);
                self.verts.push([
                    c[0] + radii[0] * st * cp,
                    c[1] + radii[1] * st * sp,
                    c[2] + radii[2] * ct,
                ]);
            }
        }
        let nl = n_lon as u32;
        let rings = (n_lat - 1) as u32;
        for k in 0..nl {
            let j = (k + 1) % nl;
            self.tri_idx(top, ring0 + k, ring0 + j, mat);
            let last = ring0 + (rings - 1) * nl;
            self.tri_idx(bottom, last + k, last + j, mat);
            for r in 0..rings - 1 {
                let a = ring0 + r * nl;
                let b = a + nl;
                self.quad_idx(a + k, a + j, b + j, b + k, mat);
            }
        }
    }

    /// Appends `other` turned by `yaw` about z and moved by `t`, with its materials mapped
    /// through `map_mat`.
    pub fn append_posed(
        &mut self,
        other: &MeshBuilder,
        yaw: f64,
        t: [f64; 3],
        map_mat: impl Fn(MatId) -> MatId,
    ) {
        let (s, c) = m::sin_cos(yaw);
        let base = self.verts.len() as u32;
        self.verts.extend(other.verts.iter().map(|p| {
            [
                c * p[0] - s * p[1] + t[0],
                s * p[0] + c * p[1] + t[1],
                p[2] + t[2],
            ]
        }));
        self.tris.extend(
            other
                .tris
                .iter()
                .map(|tr| [tr[0] + base, tr[1] + base, tr[2] + base]),
        );
        self.mats.extend(other.mats.iter().map(|&m| map_mat(m)));
    }

    /// The triangles `range` as a mesh of their own (only the vertices they use, in order
    /// of first use).
    pub fn submesh(&self, range: std::ops::Range<usize>) -> MeshBuilder {
        let mut m = MeshBuilder::new();
        let (Some(tris), Some(mats)) = (self.tris.get(range.clone()), self.mats.get(range)) else {
            return m;
        };
        m.tris = tris.to_vec();
        m.mats = mats.to_vec();
        let mut map = std::collections::HashMap::new();
        for t in &mut m.tris {
            for i in t.iter_mut() {
                let next = m.verts.len() as u32;
                let slot = *map.entry(*i).or_insert(next);
                if slot == next {
                    m.verts.push(self.verts[*i as usize]);
                }
                *i = slot;
            }
        }
        m
    }

    /// Axis-aligned bounds `(min, max)` of the vertices; `None` for an empty mesh.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.verts.first()?;
        let mut lo = first;
        let mut hi = first;
        for p in &self.verts {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        Some((lo, hi))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_have_expected_sizes_and_bounds() {
        let mut m = MeshBuilder::new();
        m.add_box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0], 0);
        assert_eq!(m.len(), 12);
        m.add_tube([0.0, 0.0, 0.0], [0.0, 0.0, 5.0], 0.5, 6, 1);
        assert_eq!(m.len(), 12 + 12 + 8);
        let (lo, hi) = m.bounds().unwrap();
        assert!((hi[2] - 5.0).abs() < 1e-12 && lo[0] >= -0.5 - 1e-12 && lo[0] < -0.4);
        let mut e = MeshBuilder::new();
        e.add_ellipsoid([0.0; 3], [1.0, 2.0, 3.0], 8, 5, 0);
        let (lo, hi) = e.bounds().unwrap();
        assert!((hi[2] - 3.0).abs() < 1e-12 && (lo[2] + 3.0).abs() < 1e-12);
        assert_eq!(e.len(), 8 * 2 + 8 * 2 * 3);
    }

    #[test]
    fn posed_append_turns_about_z() {
        let mut a = MeshBuilder::new();
        a.add_box([1.0, -0.1, 0.0], [2.0, 0.1, 1.0], 3);
        let mut b = MeshBuilder::new();
        b.append_posed(&a, std::f64::consts::FRAC_PI_2, [0.0, 0.0, 1.0], |m| m + 1);
        let (lo, hi) = b.bounds().unwrap();
        assert!((lo[1] - 1.0).abs() < 1e-9 && (hi[1] - 2.0).abs() < 1e-9);
        assert!((lo[2] - 1.0).abs() < 1e-12);
        assert!(b.mats.iter().all(|&m| m == 4));
    }
}
