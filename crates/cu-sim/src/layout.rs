//! Real-layout scenes: the objects of real KITTI label files (class, size, position, yaw)
//! placed into the simulator's LiDAR frame, around which [`crate::scene`] builds the
//! procedural street.
//!
//! A layout root is a KITTI root with `training/label_2`; its frames are the ids of
//! `ImageSets/train.txt` (or, without it, every `training/label_2/*.txt`, sorted). Frame
//! `i` of a dataset takes layout `i mod n`. Label positions are in the camera rect frame of
//! their own recording; they are mapped into the LiDAR frame with the calibration the
//! simulator uses (the labels are re-derived from that frame with the same calibration, so
//! a box comes back as it was written, up to the 2-decimal rounding). DontCare lines are
//! ignored; every other KITTI class has a mesh ([`crate::ActorKind`]).

use crate::actors::ActorKind;
use crate::error::SimError;
use crate::math as m;
use cu_core::box3::Vec3;
use cu_core::calib::Calib;
use cu_core::kitti::{self, Object, ObjectType};
use std::path::{Path, PathBuf};

/// One object of a layout, in the simulator's LiDAR frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LayoutObject {
    /// Class.
    pub kind: ActorKind,
    /// Centre of the bottom face of the box, LiDAR frame, metres.
    pub bottom_center: [f64; 3],
    /// Box dimensions `[h, w, l]`, metres.
    pub dims: [f64; 3],
    /// Heading about the LiDAR z axis, radians (0 = along +x).
    pub yaw: f64,
}

/// The objects of one label file.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The label file it came from.
    pub source: PathBuf,
    /// Its objects (DontCare lines left out), in file order.
    pub objects: Vec<LayoutObject>,
}

fn bad(path: &Path, line: usize, msg: impl Into<String>) -> SimError {
    SimError::Core(cu_core::CoreError::Parse {
        path: path.to_path_buf(),
        line,
        msg: msg.into(),
    })
}

/// Maps one parsed label line into the LiDAR frame of `calib`; `None` for DontCare.
/// `path` and `line` name the line in errors (unknown class, non-positive size, a position
/// that is not finite).
pub fn layout_object(
    o: &Object,
    calib: &Calib,
    path: &Path,
    line: usize,
) -> Result<Option<LayoutObject>, SimError> {
    if o.kind == ObjectType::DontCare {
        return Ok(None);
    }
    let Some(kind) = ActorKind::from_object_type(&o.kind) else {
        return Err(bad(
            path,
            line,
            format!("unknown class {:?} in a layout label", o.kind.as_str()),
        ));
    };
    let b = &o.box3;
    let dims = [b.h, b.w, b.l];
    if dims.iter().any(|d| !(*d > 0.0 && *d < 60.0)) {
        return Err(bad(
            path,
            line,
            format!(
                "box dimensions must be in (0, 60) m, found h {} w {} l {}",
                b.h, b.w, b.l
            ),
        ));
    }
    if [b.x, b.y, b.z].iter().any(|v| v.abs() > 500.0) {
        return Err(bad(
            path,
            line,
            format!("box location ({}, {}, {}) is out of range", b.x, b.y, b.z),
        ));
    }
    let loc = Vec3::new(b.x, b.y, b.z);
    let p = calib.rect_to_velo(&loc);
    let (s, c) = m::sin_cos(b.ry);
    let q = calib.rect_to_velo(&(loc + Vec3::new(c, 0.0, -s)));
    let yaw = m::atan2(q.y - p.y, q.x - p.x);
    Ok(Some(LayoutObject {
        kind,
        bottom_center: [p.x, p.y, p.z],
        dims,
        yaw,
    }))
}

/// Parses the text of one label file into a layout.
pub fn parse_layout(text: &str, path: &Path, calib: &Calib) -> Result<Layout, SimError> {
    let mut objects = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let o = Object::parse_line(l, path, i + 1)?;
        if o.score.is_some() {
            return Err(bad(
                path,
                i + 1,
                "a layout label has 15 fields (this line has a score)",
            ));
        }
        if let Some(obj) = layout_object(&o, calib, path, i + 1)? {
            objects.push(obj);
        }
    }
    Ok(Layout {
        source: path.to_path_buf(),
        objects,
    })
}

/// The label files of a layout root, in frame order (see the module docs).
pub fn layout_files(root: &Path) -> Result<Vec<PathBuf>, SimError> {
    let kitti_root = cu_core::KittiRoot::new(root);
    let labels = kitti_root.label_dir();
    let split = kitti_root.split_list("train");
    let ids = if split.is_file() {
        kitti::read_split(&split)?
    } else {
        let rd =
            std::fs::read_dir(&labels).map_err(|e| SimError::io("read directory", &labels, e))?;
        let mut ids = Vec::new();
        for e in rd {
            let e = e.map_err(|e| SimError::io("read directory", &labels, e))?;
            let p = e.path();
            if p.extension().is_some_and(|x| x == "txt")
                && let Some(s) = p.file_stem()
            {
                ids.push(s.to_string_lossy().into_owned());
            }
        }
        ids.sort();
        ids
    };
    if ids.is_empty() {
        return Err(SimError::Config(format!(
            "layout root has no label files: {}",
            labels.display()
        )));
    }
    Ok(ids.into_iter().map(|id| kitti_root.label(&id)).collect())
}

/// Reads every layout of `root` (see the module docs), mapped with `calib`.
pub fn load_layouts(root: &Path, calib: &Calib) -> Result<Vec<Layout>, SimError> {
    layout_files(root)?
        .into_iter()
        .map(|p| {
            let text = std::fs::read_to_string(&p).map_err(|e| SimError::io("read", &p, e))?;
            parse_layout(&text, &p, calib)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::default_calib;

    const LINE: &str =
        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59";

    #[test]
    fn a_label_maps_into_the_lidar_frame_and_back() {
        let calib = default_calib().unwrap();
        let text = format!("{LINE}\nDontCare -1 -1 -10 1 2 3 4 -1 -1 -1 -1000 -1000 -1000 -10\n");
        let l = parse_layout(&text, Path::new("x.txt"), &calib).unwrap();
        assert_eq!(l.objects.len(), 1);
        let o = &l.objects[0];
        assert_eq!(o.kind, ActorKind::Car);
        assert_eq!(o.dims, [1.65, 1.67, 3.64]);
        // 46.7 m ahead of the camera is about 47 m ahead of the velodyne, near the ground.
        assert!((o.bottom_center[0] - 47.0).abs() < 0.5, "{o:?}");
        assert!((o.bottom_center[2] + 1.5).abs() < 0.4, "{o:?}");
        // KITTI's yaw convention: LiDAR yaw = -ry - pi/2 (up to the small calibration tilt).
        assert!(
            (o.yaw - (1.59 - std::f64::consts::FRAC_PI_2)).abs() < 0.01,
            "{o:?}"
        );
        let actor = crate::scene::Actor {
            kind: o.kind,
            bottom_center: o.bottom_center,
            dims: o.dims,
            yaw: o.yaw,
            moving: false,
            tri_start: 0,
            tri_end: 0,
        };
        let b = crate::label::round_box(&crate::label::actor_box(&actor, &calib));
        let want = Object::parse_line(LINE, Path::new("x"), 1).unwrap().box3;
        assert_eq!(b, want);
    }

    #[test]
    fn malformed_layout_lines_name_file_and_line() {
        let calib = default_calib().unwrap();
        let cases = [
            format!("{LINE}\nCar 0 0 0 1 2 3 4 1.5 1.6"),
            format!("{LINE}\nBus 0.00 0 -1.58 1 2 3 4 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59"),
            format!("{LINE}\nCar 0.00 0 -1.58 1 2 3 4 0 1.67 3.64 -0.65 1.71 46.70 -1.59"),
            format!("{LINE}\n{LINE} 0.9"),
        ];
        for text in cases {
            let e = parse_layout(&text, Path::new("dir/000007.txt"), &calib).unwrap_err();
            assert!(e.to_string().ends_with("dir/000007.txt:2"), "{e}");
        }
    }
}
