//! Evaluation inputs that do not come from a KITTI object root: frames built from column
//! arrays (the per-frame annotation dicts that Python toolkits such as OpenPCDet pass to
//! their KITTI evaluation) and frames read from a bare label directory.
//!
//! Both give the same [`FrameData`] as [`crate::load_frames`] for the same numbers, so
//! [`crate::evaluate`] returns the same report bit for bit: columns of `f64` hold exactly
//! the values that parsing the text of a label file gives.

use crate::dataset::{EvalError, read_results};
use crate::kitti_ap::FrameData;
use cu_core::Box3;
use cu_core::calib::Rect;
use cu_core::kitti::{Object, ObjectType, read_objects};
use rayon::prelude::*;
use std::path::Path;

/// The objects of one frame as columns, one row per object, in file order.
///
/// The layout is OpenPCDet's (`kitti_common.get_label_anno`): `bbox` rows are
/// `x1 y1 x2 y2` (px), `dimensions` rows are **`l h w`** (m; a label file holds `h w l`),
/// `location` rows are the bottom-face centre `x y z` in the camera rect frame (m),
/// `alpha` and `rotation_y` are radians. Flat slices are row-major (`bbox[4 * i + k]`).
#[derive(Debug, Clone, Copy)]
pub struct Columns<'a> {
    /// Class names (case-insensitive, as in label files; `DontCare` included).
    pub name: &'a [String],
    /// Truncation, one per row.
    pub truncated: &'a [f64],
    /// Occlusion level, one per row; each must be an integer.
    pub occluded: &'a [f64],
    /// Observation angle, one per row.
    pub alpha: &'a [f64],
    /// 2D boxes, 4 values per row.
    pub bbox: &'a [f64],
    /// Box sizes `l h w`, 3 values per row.
    pub dimensions: &'a [f64],
    /// Bottom-face centres `x y z`, 3 values per row.
    pub location: &'a [f64],
    /// Yaw about the camera y axis, one per row.
    pub rotation_y: &'a [f64],
    /// Scores, one per row: required for detections, `None` for ground truth.
    pub score: Option<&'a [f64]>,
}

/// Why columns do not describe a frame's objects; `field` is the column's name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ColumnError {
    /// A column's length does not match the number of names.
    #[error(
        "field {field:?} has {found} values, expected {expected} ({per_row} per row for {rows} names)"
    )]
    Length {
        /// The column.
        field: &'static str,
        /// Values found.
        found: usize,
        /// Values expected (`per_row * rows`).
        expected: usize,
        /// Values per row.
        per_row: usize,
        /// Number of rows (names).
        rows: usize,
    },
    /// A value is NaN or infinite.
    #[error("field {field:?} row {row} is not finite: {value}")]
    NotFinite {
        /// The column.
        field: &'static str,
        /// 0-based row.
        row: usize,
        /// The value.
        value: f64,
    },
    /// An occlusion level is not an integer.
    #[error("field \"occluded\" row {row} is not an integer: {value}")]
    NotInteger {
        /// 0-based row.
        row: usize,
        /// The value.
        value: f64,
    },
    /// Detections without scores.
    #[error("field \"score\" is required for detections")]
    MissingScore,
}

fn check_len(
    field: &'static str,
    v: &[f64],
    per_row: usize,
    rows: usize,
) -> Result<(), ColumnError> {
    let expected = per_row * rows;
    if v.len() != expected {
        return Err(ColumnError::Length {
            field,
            found: v.len(),
            expected,
            per_row,
            rows,
        });
    }
    if let Some((i, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(ColumnError::NotFinite {
            field,
            row: i / per_row,
            value,
        });
    }
    Ok(())
}

impl Columns<'_> {
    /// Checks lengths and values and builds the objects. `detections` requires scores.
    pub fn to_objects(&self, detections: bool) -> Result<Vec<Object>, ColumnError> {
        let n = self.name.len();
        check_len("truncated", self.truncated, 1, n)?;
        check_len("occluded", self.occluded, 1, n)?;
        check_len("alpha", self.alpha, 1, n)?;
        check_len("bbox", self.bbox, 4, n)?;
        check_len("dimensions", self.dimensions, 3, n)?;
        check_len("location", self.location, 3, n)?;
        check_len("rotation_y", self.rotation_y, 1, n)?;
        let score = match (detections, self.score) {
            (true, None) => return Err(ColumnError::MissingScore),
            (true, Some(s)) => {
                check_len("score", s, 1, n)?;
                Some(s)
            }
            (false, _) => None,
        };
        if let Some((row, &value)) = self
            .occluded
            .iter()
            .enumerate()
            .find(|(_, o)| o.fract() != 0.0 || o.abs() > f64::from(i32::MAX))
        {
            return Err(ColumnError::NotInteger { row, value });
        }
        Ok((0..n)
            .map(|i| {
                let (b, d, l) = (
                    &self.bbox[4 * i..],
                    &self.dimensions[3 * i..],
                    &self.location[3 * i..],
                );
                Object {
                    kind: ObjectType::parse(&self.name[i]),
                    truncated: self.truncated[i],
                    occluded: self.occluded[i] as i32,
                    alpha: self.alpha[i],
                    bbox: Rect {
                        x1: b[0],
                        y1: b[1],
                        x2: b[2],
                        y2: b[3],
                    },
                    // l h w -> the label file's h w l.
                    box3: Box3::from_kitti(d[1], d[2], d[0], l[0], l[1], l[2], self.rotation_y[i]),
                    score: score.map(|s| s[i]),
                }
            })
            .collect())
    }
}

/// The ids of a bare label directory: the stems of its `*.txt` files, sorted.
pub fn label_ids(label_dir: &Path) -> Result<Vec<String>, EvalError> {
    let io = |e| cu_core::CoreError::io("list", label_dir, e);
    let mut ids = Vec::new();
    for entry in std::fs::read_dir(label_dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if path.extension().is_some_and(|e| e == "txt")
            && path.is_file()
            && let Some(stem) = path.file_stem().and_then(|s| s.to_str())
        {
            ids.push(stem.to_string());
        }
    }
    ids.sort();
    if ids.is_empty() {
        return Err(EvalError::EmptySplit {
            path: label_dir.to_path_buf(),
        });
    }
    Ok(ids)
}

/// Loads frames `ids` from a bare label directory (`<label_dir>/<id>.txt`, required) and a
/// result directory (`<pred_dir>/<id>.txt`; a missing file means no detections), in
/// parallel, with the same parsing as [`crate::load_frames`].
pub fn load_label_dir(
    label_dir: &Path,
    pred_dir: &Path,
    ids: &[String],
) -> Result<Vec<FrameData>, EvalError> {
    ids.par_iter()
        .map(|id| {
            let gt = read_objects(&label_dir.join(format!("{id}.txt")))?;
            let det = read_results(&pred_dir.join(format!("{id}.txt")))?;
            Ok(FrameData { gt, det })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use cu_core::kitti::parse_objects;

    const GT: &str = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n\
        DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n";

    /// The columns of parsed objects, as OpenPCDet's `get_label_anno` builds them.
    struct Owned {
        name: Vec<String>,
        cols: [Vec<f64>; 8],
    }

    fn columns_of(objs: &[Object]) -> Owned {
        let mut cols: [Vec<f64>; 8] = Default::default();
        for o in objs {
            cols[0].push(o.truncated);
            cols[1].push(f64::from(o.occluded));
            cols[2].push(o.alpha);
            cols[3].extend([o.bbox.x1, o.bbox.y1, o.bbox.x2, o.bbox.y2]);
            cols[4].extend([o.box3.l, o.box3.h, o.box3.w]);
            cols[5].extend([o.box3.x, o.box3.y, o.box3.z]);
            cols[6].push(o.box3.ry);
            cols[7].push(o.score.unwrap_or(0.0));
        }
        Owned {
            name: objs.iter().map(|o| o.kind.as_str().to_string()).collect(),
            cols,
        }
    }

    impl Owned {
        fn view(&self) -> Columns<'_> {
            let c = &self.cols;
            Columns {
                name: &self.name,
                truncated: &c[0],
                occluded: &c[1],
                alpha: &c[2],
                bbox: &c[3],
                dimensions: &c[4],
                location: &c[5],
                rotation_y: &c[6],
                score: Some(&c[7]),
            }
        }
    }

    #[test]
    fn columns_give_the_parsed_objects() {
        let objs = parse_objects(GT, Path::new("gt")).unwrap();
        let owned = columns_of(&objs);
        let gt = owned.view().to_objects(false).unwrap();
        assert_eq!(gt, objs);
        let det = owned.view().to_objects(true).unwrap();
        assert_eq!(det[0].score, Some(0.0));
        assert_eq!(det[0].box3, objs[0].box3);
    }

    #[test]
    fn bad_columns_name_the_field() {
        let objs = parse_objects(GT, Path::new("gt")).unwrap();
        let mut owned = columns_of(&objs);
        owned.cols[4].pop();
        let e = owned.view().to_objects(false).unwrap_err();
        assert!(
            matches!(
                e,
                ColumnError::Length {
                    field: "dimensions",
                    found: 5,
                    expected: 6,
                    ..
                }
            ),
            "{e}"
        );
        let mut owned = columns_of(&objs);
        owned.cols[5][4] = f64::NAN;
        let e = owned.view().to_objects(false).unwrap_err();
        assert_eq!(e.to_string(), "field \"location\" row 1 is not finite: NaN");
        let mut owned = columns_of(&objs);
        owned.cols[1][0] = 0.5;
        let e = owned.view().to_objects(false).unwrap_err();
        assert_eq!(e, ColumnError::NotInteger { row: 0, value: 0.5 });
        let owned = columns_of(&objs);
        let mut v = owned.view();
        v.score = None;
        assert_eq!(v.to_objects(true).unwrap_err(), ColumnError::MissingScore);
        assert!(v.to_objects(false).is_ok());
    }

    #[test]
    fn label_dir_frames_equal_the_root_frames() {
        let root = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
            .join("tests/data/eval_fixture");
        let labels = root.join("training/label_2");
        let ids = label_ids(&labels).unwrap();
        assert_eq!(ids.len(), 200);
        let (root_ids, want) = crate::load_frames(
            &root,
            &root.join("ImageSets/val.txt"),
            &root.join("pred"),
            &|| {},
        )
        .unwrap();
        assert_eq!(ids, root_ids);
        let got = load_label_dir(&labels, &root.join("pred"), &ids).unwrap();
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert_eq!((&g.gt, &g.det), (&w.gt, &w.det));
        }
        assert!(matches!(
            label_ids(&root.join("pred/missing")),
            Err(EvalError::Core(_))
        ));
    }
}
