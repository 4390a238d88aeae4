//! KITTI calibration: velodyne <-> camera rect <-> image of camera 2.
//!
//! A KITTI object calib file has lines `KEY: v1 v2 ...` for `P0`..`P3` (3x4, row-major),
//! `R0_rect` (3x3) and `Tr_velo_to_cam` (3x4), and usually `Tr_imu_to_velo`. `cu` needs
//! `P2`, `R0_rect` and `Tr_velo_to_cam`:
//!
//! ```text
//! p_rect  = R0_rect * (Tr_velo_to_cam * [p_velo; 1])
//! [u v 1] ~ P2 * [p_rect; 1]
//! ```

use crate::box3::{Box3, Vec3};
use crate::error::{CoreError, Result};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector4};
use std::path::Path;

/// An axis-aligned image rectangle in pixels: `x1 <= x2`, `y1 <= y2` (KITTI's 2D box).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rect {
    /// Left, px.
    pub x1: f64,
    /// Top, px.
    pub y1: f64,
    /// Right, px.
    pub x2: f64,
    /// Bottom, px.
    pub y2: f64,
}

impl Rect {
    /// Width `x2 - x1` (no "+1 pixel"), px.
    pub fn width(&self) -> f64 {
        self.x2 - self.x1
    }
    /// Height `y2 - y1`, px: what KITTI's difficulty levels threshold.
    pub fn height(&self) -> f64 {
        self.y2 - self.y1
    }
    /// Area, px^2 (0 for an empty or inverted rectangle).
    pub fn area(&self) -> f64 {
        self.width().max(0.0) * self.height().max(0.0)
    }

    /// The rectangle clipped to an image of `image_size` (width, height) px: every edge
    /// clamped to `[0, W - 1] x [0, H - 1]`, as KITTI's 2D boxes are.
    pub fn clip(&self, image_size: (f64, f64)) -> Self {
        let (w, h) = image_size;
        Self {
            x1: self.x1.clamp(0.0, w - 1.0),
            y1: self.y1.clamp(0.0, h - 1.0),
            x2: self.x2.clamp(0.0, w - 1.0),
            y2: self.y2.clamp(0.0, h - 1.0),
        }
    }

    /// The empty start of a bounding rectangle (`+inf` corners, see [`Rect::add`]).
    const EMPTY: Self = Self {
        x1: f64::INFINITY,
        y1: f64::INFINITY,
        x2: f64::NEG_INFINITY,
        y2: f64::NEG_INFINITY,
    };

    /// Grows the rectangle to hold the point `(u, v)`.
    fn add(&mut self, u: f64, v: f64) {
        self.x1 = self.x1.min(u);
        self.y1 = self.y1.min(v);
        self.x2 = self.x2.max(u);
        self.y2 = self.y2.max(v);
    }
}

/// Corners nearer than this depth (metres) make a 3D box have no 2D box
/// ([`Calib::box_to_rect`]): KITTI labels only boxes in front of the camera.
pub const NEAR_DEPTH: f64 = 0.1;

/// Width and height of KITTI's colour images in pixels (most frames; a few are 1224-1241 px
/// wide).
pub const KITTI_IMAGE_SIZE: (f64, f64) = (1242.0, 375.0);

/// The calibration of one KITTI frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// Projection of camera 2 (left colour), 3x4, applied to rect coordinates.
    pub p2: Matrix3x4<f64>,
    /// Rectifying rotation of camera 0.
    pub r0_rect: Matrix3<f64>,
    /// Rigid transform velodyne -> camera 0 (unrectified), 3x4.
    pub tr_velo_to_cam: Matrix3x4<f64>,
    velo_to_rect: Matrix4<f64>,
    rect_to_velo: Matrix4<f64>,
}

fn to4(m: &Matrix3x4<f64>) -> Matrix4<f64> {
    let mut r = Matrix4::identity();
    r.fixed_view_mut::<3, 4>(0, 0).copy_from(m);
    r
}

impl Calib {
    /// Builds a calibration from its three matrices.
    ///
    /// # Errors
    /// [`CoreError::NonFinite`] for a non-finite entry of `P2` or of the velodyne -> rect
    /// transform, [`CoreError::Singular`] if that transform is not invertible.
    pub fn new(
        p2: Matrix3x4<f64>,
        r0_rect: Matrix3<f64>,
        tr_velo_to_cam: Matrix3x4<f64>,
    ) -> Result<Self> {
        let mut r0 = Matrix4::identity();
        r0.fixed_view_mut::<3, 3>(0, 0).copy_from(&r0_rect);
        let velo_to_rect = r0 * to4(&tr_velo_to_cam);
        if let Some(v) = p2
            .iter()
            .chain(velo_to_rect.iter())
            .find(|v| !v.is_finite())
        {
            return Err(CoreError::NonFinite {
                what: "calibration: an entry of P2 or of R0_rect * Tr_velo_to_cam".into(),
                value: *v,
            });
        }
        let rect_to_velo = velo_to_rect.try_inverse().ok_or(CoreError::Singular {
            what: "calibration: the velodyne -> rect transform R0_rect * Tr_velo_to_cam",
        })?;
        Ok(Self {
            p2,
            r0_rect,
            tr_velo_to_cam,
            velo_to_rect,
            rect_to_velo,
        })
    }

    /// Parses the text of a KITTI calib file; `path` only names the file in errors.
    ///
    /// ```
    /// use cu_core::{Calib, CoreError, Vec3};
    /// use std::path::Path;
    ///
    /// let text = "P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003\n\
    ///             R0_rect: 1 0 0 0 1 0 0 0 1\n\
    ///             Tr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n";
    /// let calib = Calib::parse(text, Path::new("calib/000001.txt"))?;
    /// // 10 m ahead of the LiDAR is 9.73 m ahead of the camera (z forward, y down).
    /// let p = calib.velo_to_rect(&Vec3::new(10.0, 0.0, 0.0));
    /// assert!((p - Vec3::new(0.0, -0.08, 9.73)).norm() < 1e-12);
    /// assert!((calib.rect_to_velo(&p) - Vec3::new(10.0, 0.0, 0.0)).norm() < 1e-12);
    /// // A malformed line is an error naming the file and the line.
    /// let e = Calib::parse("P2: 1 2 three\n", Path::new("calib/000002.txt"));
    /// assert!(matches!(e, Err(CoreError::Parse { line: 1, .. })));
    /// # Ok::<(), CoreError>(())
    /// ```
    /// Tolerates CRLF, blank lines, a leading UTF-8 byte order mark and unknown keys; requires `P2`, `R0_rect` and
    /// `Tr_velo_to_cam` (the raw-data name `Tr_velo_cam` is accepted too).
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let mut p2 = None;
        let mut r0 = None;
        let mut tr = None;
        for (i, raw) in crate::kitti::strip_bom(text).lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() {
                continue;
            }
            let Some((key, vals)) = line.split_once(':') else {
                return Err(CoreError::Parse {
                    path: path.into(),
                    line: i + 1,
                    msg: "expected `KEY: values`".into(),
                });
            };
            let parse_vals = |n: usize| -> Result<Vec<f64>> {
                let v: Vec<f64> = vals
                    .split_whitespace()
                    .map(str::parse::<f64>)
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|e| CoreError::Parse {
                        path: path.into(),
                        line: i + 1,
                        msg: format!("{}: not a number ({e})", crate::kitti::shorten(key)),
                    })?;
                if v.len() != n || v.iter().any(|x| !x.is_finite()) {
                    return Err(CoreError::Parse {
                        path: path.into(),
                        line: i + 1,
                        msg: format!(
                            "{}: expected {n} finite numbers, found {}",
                            crate::kitti::shorten(key),
                            v.len()
                        ),
                    });
                }
                Ok(v)
            };
            match key.trim() {
                "P2" => p2 = Some(Matrix3x4::from_row_slice(&parse_vals(12)?)),
                "R0_rect" | "R_rect" => r0 = Some(Matrix3::from_row_slice(&parse_vals(9)?)),
                "Tr_velo_to_cam" | "Tr_velo_cam" => {
                    tr = Some(Matrix3x4::from_row_slice(&parse_vals(12)?))
                }
                _ => {}
            }
        }
        let missing = |k: &str| CoreError::Format {
            path: path.into(),
            msg: format!("calib has no {k}"),
        };
        let calib = Self::new(
            p2.ok_or_else(|| missing("P2"))?,
            r0.ok_or_else(|| missing("R0_rect"))?,
            tr.ok_or_else(|| missing("Tr_velo_to_cam"))?,
        );
        calib.map_err(|e| CoreError::Format {
            path: path.into(),
            msg: e.to_string(),
        })
    }

    /// Reads and parses a KITTI calib file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = crate::kitti::read_text(path)?;
        Self::parse(&text, path)
    }

    /// Writes the calibration in KITTI's format (P0, P1, P3 copied from P2 since `cu`
    /// keeps only camera 2; `Tr_imu_to_velo` as identity).
    pub fn to_kitti_string(&self) -> String {
        let fmt = |vals: &[f64]| {
            vals.iter()
                .map(|v| format!("{v:.12e}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let row3x4 = |m: &Matrix3x4<f64>| {
            let mut v = Vec::with_capacity(12);
            for r in 0..3 {
                for c in 0..4 {
                    v.push(m[(r, c)]);
                }
            }
            v
        };
        let mut r0 = Vec::with_capacity(9);
        for r in 0..3 {
            for c in 0..3 {
                r0.push(self.r0_rect[(r, c)]);
            }
        }
        let p2 = fmt(&row3x4(&self.p2));
        let ident = fmt(&row3x4(&Matrix3x4::identity()));
        format!(
            "P0: {p2}\nP1: {p2}\nP2: {p2}\nP3: {p2}\nR0_rect: {}\nTr_velo_to_cam: {}\nTr_imu_to_velo: {ident}\n",
            fmt(&r0),
            fmt(&row3x4(&self.tr_velo_to_cam)),
        )
    }

    /// Velodyne point (x forward, y left, z up) to camera rect coordinates: the one
    /// velo -> rect of the project.
    ///
    /// `f64`, first `Tr_velo_to_cam` then `R0_rect`, each row summed left to right
    /// (`x t0 + y t1 + z t2 + t3`, then `c0 r0 + c1 r1 + c2 r2`): the operation order of
    /// `cumodels.data.Calib.velo_to_rect`, so that the network's input points (cast to `f32`)
    /// are the ones PyTorch sees.
    pub fn velo_to_rect(&self, p: &Vec3) -> Vec3 {
        let t = &self.tr_velo_to_cam;
        let c = |r: usize| p.x * t[(r, 0)] + p.y * t[(r, 1)] + p.z * t[(r, 2)] + t[(r, 3)];
        let cam = [c(0), c(1), c(2)];
        let r0 = &self.r0_rect;
        let r = |r: usize| cam[0] * r0[(r, 0)] + cam[1] * r0[(r, 1)] + cam[2] * r0[(r, 2)];
        Vec3::new(r(0), r(1), r(2))
    }

    /// Camera rect point to velodyne coordinates (inverse of [`Self::velo_to_rect`], through
    /// the inverted 4x4 transform).
    pub fn rect_to_velo(&self, p: &Vec3) -> Vec3 {
        (self.rect_to_velo * Vector4::new(p.x, p.y, p.z, 1.0)).xyz()
    }

    /// The 4x4 homogeneous transform velodyne -> rect.
    pub fn velo_to_rect_matrix(&self) -> &Matrix4<f64> {
        &self.velo_to_rect
    }

    /// Projects a rect point into image 2: `(u, v, depth)`, where depth is the homogeneous
    /// coordinate (> 0 in front of the camera). `u, v` are meaningless for depth <= 0.
    ///
    /// The one projection of the project, in `f64`: `h_r = x P_r0 + y P_r1 + z P_r2 + P_r3`
    /// (left to right, as `cumodels.data.Calib.project`), `u = h_0 / h_2`, `v = h_1 / h_2`.
    pub fn project(&self, p: &Vec3) -> (f64, f64, f64) {
        let m = &self.p2;
        let h = |r: usize| p.x * m[(r, 0)] + p.y * m[(r, 1)] + p.z * m[(r, 2)] + m[(r, 3)];
        let depth = h(2);
        (h(0) / depth, h(1) / depth, depth)
    }

    /// The 2D box of a 3D box: the bounding rectangle of its 8 projected corners, clipped to
    /// an image of `image_size` (width, height) px. `None` if a corner is behind the camera
    /// (depth < 0.1 m), as KITTI labels only boxes in front of it.
    pub fn box_to_rect(&self, b: &Box3, image_size: (f64, f64)) -> Option<Rect> {
        Some(self.box_to_rect_unclipped(b)?.clip(image_size))
    }

    /// The bounding rectangle of the 8 projected corners without clipping; `None` if a
    /// corner is behind the camera (depth < 0.1 m).
    pub fn box_to_rect_unclipped(&self, b: &Box3) -> Option<Rect> {
        let mut r = Rect::EMPTY;
        for c in b.corners() {
            let (u, v, d) = self.project(&c);
            if d < NEAR_DEPTH {
                return None;
            }
            r.add(u, v);
        }
        Some(r)
    }

    /// The 12 edges of a box ([`crate::box3::BOX_EDGES`]) clipped at the plane at depth
    /// `near` (metres) and projected into image 2: one segment `[(u, v), (u, v)]` per edge
    /// with a part in front of that plane (an edge crossing it ends at the crossing), in the
    /// order of `BOX_EDGES`. An edge entirely behind `near` is left out, so a box entirely
    /// behind it has none. Unclipped to the image.
    pub fn visible_edges(&self, b: &Box3, near: f64) -> Vec<[(f64, f64); 2]> {
        let c = b.corners();
        let depth = |p: &Vec3| self.project(p).2;
        let uv = |p: &Vec3| {
            let (u, v, _) = self.project(p);
            (u, v)
        };
        let mut edges = Vec::with_capacity(crate::box3::BOX_EDGES.len());
        for (i, j) in crate::box3::BOX_EDGES {
            let (a, bb) = (c[i], c[j]);
            let (da, db) = (depth(&a), depth(&bb));
            let cross = || a + (bb - a) * ((near - da) / (db - da));
            let seg = match (da >= near, db >= near) {
                (true, true) => [uv(&a), uv(&bb)],
                (true, false) => [uv(&a), uv(&cross())],
                (false, true) => [uv(&cross()), uv(&bb)],
                (false, false) => continue,
            };
            edges.push(seg);
        }
        edges
    }

    /// The bounding rectangle of the projection of a box's part in front of the plane at
    /// depth `near` (metres): the ends of its [`Self::visible_edges`]. Equals
    /// [`Self::box_to_rect_unclipped`] when every corner is in front of [`NEAR_DEPTH`];
    /// `None` if the box lies entirely behind `near`. Unclipped to the image (see
    /// [`Rect::clip`]).
    pub fn visible_rect(&self, b: &Box3, near: f64) -> Option<Rect> {
        if near <= NEAR_DEPTH
            && let Some(r) = self.box_to_rect_unclipped(b)
        {
            return Some(r);
        }
        let edges = self.visible_edges(b, near);
        let mut r = Rect::EMPTY;
        for (u, v) in edges.iter().flatten() {
            r.add(*u, *v);
        }
        (!edges.is_empty()).then_some(r)
    }

    /// True if the rect point projects inside an image of `image_size` px and lies in front
    /// of the camera (depth > 0).
    pub fn in_image(&self, p: &Vec3, image_size: (f64, f64)) -> bool {
        let (u, v, d) = self.project(p);
        d > 0.0 && u >= 0.0 && u < image_size.0 && v >= 0.0 && v < image_size.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const SAMPLE: &str = "P0: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0\r\n\
P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03\r\n\
R0_rect: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01\r\n\
Tr_velo_to_cam: 7.533745e-03 -9.999714e-01 -6.166020e-04 -4.069766e-03 1.480249e-02 7.280733e-04 -9.998902e-01 -7.631618e-02 9.998621e-01 7.523790e-03 1.480755e-02 -2.717806e-01\r\n\r\n";

    #[test]
    fn parses_crlf_and_roundtrips_points() {
        let c = Calib::parse(SAMPLE, Path::new("x.txt")).unwrap();
        let p = Vec3::new(10.0, 2.0, -1.0);
        let r = c.velo_to_rect(&p);
        // Velodyne forward is camera forward (z), left is camera -x, up is camera -y.
        assert!(r.z > 9.5 && r.x < -1.5 && r.y > 0.5);
        assert_relative_eq!(c.rect_to_velo(&r), p, epsilon = 1e-9);
        let again = Calib::parse(&c.to_kitti_string(), Path::new("y.txt")).unwrap();
        assert_relative_eq!(again.velo_to_rect(&p), r, epsilon = 1e-9);
    }

    #[test]
    fn missing_p2_is_an_error_naming_the_file() {
        let text = SAMPLE.replace("P2:", "P9:");
        let e = Calib::parse(&text, Path::new("calib/000007.txt")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("P2") && msg.ends_with("calib/000007.txt"),
            "{msg}"
        );
    }

    #[test]
    fn singular_or_non_finite_matrices_are_refused() {
        let c = Calib::parse(SAMPLE, Path::new("x.txt")).unwrap();
        let e = Calib::new(c.p2, Matrix3::zeros(), c.tr_velo_to_cam);
        assert!(matches!(e, Err(CoreError::Singular { .. })), "{e:?}");
        let mut p2 = c.p2;
        p2[(1, 2)] = f64::INFINITY;
        let e = Calib::new(p2, c.r0_rect, c.tr_velo_to_cam);
        assert!(
            matches!(e, Err(CoreError::NonFinite { value, .. }) if value.is_infinite()),
            "{e:?}"
        );
        // Parsed from a file, the error names the file.
        let text: String = SAMPLE
            .lines()
            .map(|l| {
                if l.starts_with("R0_rect:") {
                    "R0_rect: 0 0 0 0 0 0 0 0 0\n".to_string()
                } else {
                    format!("{l}\n")
                }
            })
            .collect();
        let e = Calib::parse(&text, Path::new("calib/000009.txt"));
        assert!(
            matches!(&e, Err(CoreError::Format { path, msg }) if msg.contains("singular") && path.ends_with("calib/000009.txt")),
            "{e:?}"
        );
    }

    #[test]
    fn bad_number_names_the_line() {
        let text = SAMPLE.replace("2.163791e-01", "nope");
        let msg = Calib::parse(&text, Path::new("c.txt"))
            .unwrap_err()
            .to_string();
        assert!(msg.ends_with("c.txt:2"), "{msg}");
    }

    #[test]
    fn box_behind_camera_has_no_rect() {
        let c = Calib::parse(SAMPLE, Path::new("x.txt")).unwrap();
        let b = Box3::from_kitti(1.5, 1.6, 3.9, 0.0, 1.7, -5.0, 0.0);
        assert!(c.box_to_rect(&b, KITTI_IMAGE_SIZE).is_none());
    }

    #[test]
    fn visible_edges_clip_at_the_near_plane() {
        let c = Calib::parse(SAMPLE, Path::new("x.txt")).unwrap();
        let front = Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.7, 15.0, 0.3);
        let e = c.visible_edges(&front, NEAR_DEPTH);
        assert_eq!(e.len(), 12);
        let corners = front.corners();
        for (seg, (i, j)) in e.iter().zip(crate::box3::BOX_EDGES) {
            for (end, k) in seg.iter().zip([i, j]) {
                let (u, v, _) = c.project(&corners[k]);
                assert_eq!(*end, (u, v));
            }
        }
        assert_eq!(
            c.visible_rect(&front, NEAR_DEPTH),
            c.box_to_rect_unclipped(&front)
        );
        // Half behind the camera: some edges end on the plane at depth 1 m, none is dropped
        // unless both its ends are behind it, and the rectangle holds every end.
        let side = Box3::from_kitti(1.5, 1.6, 3.9, -3.0, 1.7, 0.8, 0.0);
        let near = 1.0;
        let e = c.visible_edges(&side, near);
        let ahead = |k: usize| c.project(&side.corners()[k]).2 >= near;
        let kept = crate::box3::BOX_EDGES
            .iter()
            .filter(|(i, j)| ahead(*i) || ahead(*j))
            .count();
        assert!(kept > 0 && kept < 12, "{kept}");
        assert_eq!(e.len(), kept);
        let r = c.visible_rect(&side, near).unwrap();
        for (u, v) in e.iter().flatten() {
            assert!(r.x1 <= *u && *u <= r.x2 && r.y1 <= *v && *v <= r.y2);
        }
        let behind = Box3::from_kitti(1.5, 1.6, 3.9, 0.0, 1.7, -10.0, 0.0);
        assert!(c.visible_edges(&behind, NEAR_DEPTH).is_empty());
        assert_eq!(c.visible_rect(&behind, NEAR_DEPTH), None);
    }
}
