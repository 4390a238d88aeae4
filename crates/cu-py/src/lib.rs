//! `cu_kitti._native`: the Python binding of cu-eval's exact KITTI evaluator.
//!
//! Three functions, each returning JSON as a string (the Python package `cu_kitti` turns it
//! into a dict and adds OpenPCDet's interface):
//!
//! - `evaluate_dirs(label_dir, pred_dir, ids, split_file, classes)`: label and result files,
//!   the report of `cu eval --json`.
//! - `evaluate_annos(gt_annos, dt_annos, classes)`: OpenPCDet's per-frame annotation dicts
//!   (numpy arrays), converted by [`cu_eval::frames::Columns`]; the same report.
//! - `evaluate_openpcdet(gt_annos, dt_annos, classes)`: the same dicts evaluated as
//!   OpenPCDet's `get_official_eval_result` asks (any of its six classes, several rows of
//!   minimum overlaps, its rule for computing AOS), with the 41-point precision curves.
//!
//! And cu-infer's index operations (module `index_ops`: `fps`, `ball_query`, `three_nn`,
//! `roi_pool`, `roi_pool_many`, the implementation `cu detect` runs, for training to use).
//!
//! And cu-infer's detector (module `detect`): the class `Detector` (one frame at a time, the
//! code path of `cu detect`, without the GIL), `split_frames` and `calib_beside` (where
//! `cu` finds a split's scans and a scan's calib) and `bundle_info` (a bundle's name without
//! starting ONNX Runtime).
//!
//! Every malformed input raises `ValueError` (a missing or unreadable file `OSError`) with
//! the frame and field named; nothing here panics on user input. The evaluation itself runs
//! without the GIL, on rayon's threads.

use cu_core::CoreError;
use cu_core::kitti::ObjectType;
use cu_eval::frames::{Columns, label_ids, load_label_dir};
use cu_eval::kitti_ap::{
    ClassSpec, Curve, FrameData, Metric, ap_r11, ap_r40, evaluate_specs, is_invalid_alpha,
};
use cu_eval::{ApValues, Class, EvalError, evaluate};
use numpy::{PyArrayDyn, PyArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyMapping, PySequence, PyString};
use std::path::PathBuf;

mod detect;
mod index_ops;

fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

fn eval_error(e: EvalError) -> PyErr {
    match &e {
        EvalError::Core(CoreError::Io { source, .. })
            if source.kind() == std::io::ErrorKind::NotFound =>
        {
            PyFileNotFoundError::new_err(e.to_string())
        }
        EvalError::Core(CoreError::Io { .. }) => PyOSError::new_err(e.to_string()),
        _ => value_error(e.to_string()),
    }
}

fn parse_classes(classes: Vec<String>) -> PyResult<Vec<Class>> {
    let mut out = Vec::new();
    for name in &classes {
        match Class::parse(name) {
            Some(c) => out.push(c),
            None => {
                return Err(value_error(format!(
                    "classes: unknown class {name:?} (cu_kitti evaluates Car, Pedestrian, Cyclist)"
                )));
            }
        }
    }
    if out.is_empty() {
        return Err(value_error("classes: names no class"));
    }
    Ok(out)
}

fn report_json(py: Python<'_>, frames: Vec<FrameData>, classes: &[Class]) -> PyResult<String> {
    py.detach(|| serde_json::to_string(&evaluate(&frames, classes)))
        .map_err(|e| value_error(format!("serialising the report: {e}")))
}

/// Evaluates result files against label files: `ids` (or, when `None`, the ids listed in
/// `split_file`, or, when both are `None`, every `*.txt` of `label_dir`) in
/// `label_dir/<id>.txt` and `pred_dir/<id>.txt`. Returns the report as JSON.
#[pyfunction]
#[pyo3(signature = (label_dir, pred_dir, ids, split_file, classes))]
fn evaluate_dirs(
    py: Python<'_>,
    label_dir: PathBuf,
    pred_dir: PathBuf,
    ids: Option<Vec<String>>,
    split_file: Option<PathBuf>,
    classes: Vec<String>,
) -> PyResult<String> {
    let classes = parse_classes(classes)?;
    if !label_dir.is_dir() {
        return Err(PyFileNotFoundError::new_err(format!(
            "label directory not found: {}",
            label_dir.display()
        )));
    }
    if !pred_dir.is_dir() {
        return Err(PyFileNotFoundError::new_err(format!(
            "prediction directory not found: {}",
            pred_dir.display()
        )));
    }
    let frames = py
        .detach(|| {
            let ids = match (ids, &split_file) {
                (Some(ids), _) => ids,
                (None, Some(f)) => {
                    let ids = cu_core::kitti::read_split(f)?;
                    if ids.is_empty() {
                        return Err(EvalError::EmptySplit { path: f.clone() });
                    }
                    ids
                }
                (None, None) => label_ids(&label_dir)?,
            };
            load_label_dir(&label_dir, &pred_dir, &ids)
        })
        .map_err(eval_error)?;
    report_json(py, frames, &classes)
}

/// One numeric field of an annotation dict as `f64` values (row-major) and its shape.
fn numeric(value: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, Vec<usize>)> {
    macro_rules! try_dtype {
        ($t:ty) => {
            if let Ok(a) = value.cast::<PyArrayDyn<$t>>() {
                let r = a.try_readonly()?;
                let view = r.as_array();
                return Ok((
                    view.iter().map(|&x| x as f64).collect(),
                    view.shape().to_vec(),
                ));
            }
        };
    }
    if let Ok(a) = value.cast::<PyArrayDyn<f64>>() {
        let r = a.try_readonly()?;
        let view = r.as_array();
        return Ok((view.iter().copied().collect(), view.shape().to_vec()));
    }
    try_dtype!(f32);
    try_dtype!(i64);
    try_dtype!(i32);
    // Anything else (lists, other dtypes): numpy's own conversion to float64.
    let np = value.py().import("numpy")?;
    let arr = np
        .getattr("asarray")?
        .call1((value, np.getattr("float64")?))?;
    let a = arr.cast::<PyArrayDyn<f64>>()?;
    let r = a.try_readonly()?;
    let view = r.as_array();
    Ok((view.iter().copied().collect(), view.shape().to_vec()))
}

/// The columns of one annotation dict, owned.
struct Anno {
    name: Vec<String>,
    /// truncated, occluded, alpha, bbox, dimensions, location, rotation_y, score.
    cols: [Vec<f64>; 8],
    has_score: bool,
}

/// Fields, values per row (0: one-dimensional).
const FIELDS: [(&str, usize); 8] = [
    ("truncated", 0),
    ("occluded", 0),
    ("alpha", 0),
    ("bbox", 4),
    ("dimensions", 3),
    ("location", 3),
    ("rotation_y", 0),
    ("score", 0),
];

fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn read_anno(anno: &Bound<'_, PyAny>, ctx: &str, detections: bool) -> PyResult<Anno> {
    let map = anno
        .cast::<PyMapping>()
        .map_err(|_| value_error(format!("{ctx}: expected a dict, got {}", type_name(anno))))?;
    let get = |field: &str| -> PyResult<Option<Bound<'_, PyAny>>> {
        if map.contains(field)? {
            Ok(Some(map.get_item(field)?))
        } else {
            Ok(None)
        }
    };
    let names = get("name")?.ok_or_else(|| value_error(format!("{ctx}: missing field 'name'")))?;
    if names.is_instance_of::<PyString>() {
        return Err(value_error(format!(
            "{ctx}['name']: expected an array of class names, got a str"
        )));
    }
    let mut name = Vec::new();
    for (i, item) in names
        .try_iter()
        .map_err(|_| value_error(format!("{ctx}['name']: expected an array of class names")))?
        .enumerate()
    {
        let item = item?;
        let s: String = item.extract().map_err(|_| {
            value_error(format!(
                "{ctx}['name'][{i}]: expected a class name (str), got {}",
                type_name(&item)
            ))
        })?;
        name.push(s);
    }
    let n = name.len();
    let mut cols: [Vec<f64>; 8] = Default::default();
    let mut has_score = false;
    for (k, &(field, per_row)) in FIELDS.iter().enumerate() {
        let Some(value) = get(field)? else {
            if field == "score" && !detections {
                continue;
            }
            return Err(value_error(format!("{ctx}: missing field '{field}'")));
        };
        let (v, shape) = numeric(&value)
            .map_err(|e| value_error(format!("{ctx}['{field}']: not a numeric array ({e})")))?;
        let ok = if n == 0 {
            v.is_empty()
        } else if per_row == 0 {
            shape == [n]
        } else {
            shape == [n, per_row]
        };
        if !ok {
            let want = if per_row == 0 {
                format!("({n},)")
            } else {
                format!("({n}, {per_row})")
            };
            return Err(value_error(format!(
                "{ctx}['{field}']: shape {} does not match {n} names: expected {want}",
                shape_text(&shape)
            )));
        }
        if field == "score" {
            has_score = true;
        }
        cols[k] = v;
    }
    Ok(Anno {
        name,
        cols,
        has_score,
    })
}

fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type()
        .name()
        .map_or_else(|_| "?".to_string(), |n| n.to_string())
}

fn frames_of(
    annos: &Bound<'_, PySequence>,
    what: &str,
    detections: bool,
) -> PyResult<Vec<Vec<cu_core::kitti::Object>>> {
    let n = annos.len()?;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let ctx = format!("{what}[{i}]");
        let a = read_anno(&annos.get_item(i)?, &ctx, detections)?;
        let c = &a.cols;
        let columns = Columns {
            name: &a.name,
            truncated: &c[0],
            occluded: &c[1],
            alpha: &c[2],
            bbox: &c[3],
            dimensions: &c[4],
            location: &c[5],
            rotation_y: &c[6],
            score: a.has_score.then_some(&c[7][..]),
        };
        out.push(
            columns
                .to_objects(detections)
                .map_err(|e| value_error(format!("{ctx}: {e}")))?,
        );
    }
    Ok(out)
}

fn sequence<'py>(v: &Bound<'py, PyAny>, what: &str) -> PyResult<Bound<'py, PySequence>> {
    if v.is_instance_of::<PyString>() {
        return Err(value_error(format!(
            "{what}: expected a list of dicts, got a str"
        )));
    }
    v.cast::<PySequence>().cloned().map_err(|_| {
        value_error(format!(
            "{what}: expected a list of dicts, got {}",
            type_name(v)
        ))
    })
}

/// Evaluates OpenPCDet's annotation dicts: `gt_annos[i]` and `dt_annos[i]` are frame `i`'s
/// ground truth and detections (`dimensions` in OpenPCDet's `l h w` order). Returns the
/// report as JSON.
#[pyfunction]
#[pyo3(signature = (gt_annos, dt_annos, classes))]
fn evaluate_annos(
    py: Python<'_>,
    gt_annos: &Bound<'_, PyAny>,
    dt_annos: &Bound<'_, PyAny>,
    classes: Vec<String>,
) -> PyResult<String> {
    let classes = parse_classes(classes)?;
    let frames = annos_frames(gt_annos, dt_annos)?;
    report_json(py, frames, &classes)
}

/// The frames of OpenPCDet's annotation dicts (the same number of GT and detection frames,
/// at least one).
fn annos_frames(
    gt_annos: &Bound<'_, PyAny>,
    dt_annos: &Bound<'_, PyAny>,
) -> PyResult<Vec<FrameData>> {
    let gt = frames_of(&sequence(gt_annos, "gt_annos")?, "gt_annos", false)?;
    let dt = frames_of(&sequence(dt_annos, "dt_annos")?, "dt_annos", true)?;
    if gt.len() != dt.len() {
        return Err(value_error(format!(
            "gt_annos has {} frames but dt_annos has {}",
            gt.len(),
            dt.len()
        )));
    }
    if gt.is_empty() {
        return Err(value_error("gt_annos: no frame"));
    }
    Ok(gt
        .into_iter()
        .zip(dt)
        .map(|(gt, det)| FrameData { gt, det })
        .collect())
}

/// The classes OpenPCDet's `get_official_eval_result` knows (its `class_to_name`, ids 0-5).
const OPENPCDET_CLASSES: [ObjectType; 6] = [
    ObjectType::Car,
    ObjectType::Pedestrian,
    ObjectType::Cyclist,
    ObjectType::Van,
    ObjectType::PersonSitting,
    ObjectType::Truck,
];

/// OpenPCDet's rule for whether AOS is computed: from the first frame that has detections,
/// its first detection's alpha alone (-10 means none), not the devkit's "every detection".
fn openpcdet_computes_aos(frames: &[FrameData]) -> bool {
    frames
        .iter()
        .find_map(|f| f.det.first())
        .is_some_and(|d| !is_invalid_alpha(d.alpha))
}

fn ap_of(c: &[Curve; 3], curve: impl Fn(&Curve) -> Option<&[f64]>) -> Option<ApValues> {
    let [e, m, h] = [curve(&c[0])?, curve(&c[1])?, curve(&c[2])?];
    Some(ApValues {
        r11: [ap_r11(e), ap_r11(m), ap_r11(h)],
        r40: [ap_r40(e), ap_r40(m), ap_r40(h)],
    })
}

/// Evaluates OpenPCDet's annotation dicts as its `get_official_eval_result` does: each of
/// `classes` is `(name, rows)`, a class of OpenPCDet's six (Car, Pedestrian, Cyclist, Van,
/// Person_sitting, Truck; the devkit's neighbour rule) and its rows of minimum overlaps
/// `[bbox, bev, 3d]`; AOS is computed by OpenPCDet's rule. Returns JSON
/// `{"aos": bool, "classes": [{"name", "gt": [e, m, h], "rows": [{"min_overlap": [3],
/// "ap": {metric: {"R11": [3], "R40": [3]}}, "precision": {metric: [[41] x 3]}}]}]}`, with
/// metric in `bbox`, `bev`, `3d` and, when AOS is computed, `aos` (AP in percent, precision
/// in [0, 1]).
#[pyfunction]
#[pyo3(signature = (gt_annos, dt_annos, classes))]
fn evaluate_openpcdet(
    py: Python<'_>,
    gt_annos: &Bound<'_, PyAny>,
    dt_annos: &Bound<'_, PyAny>,
    classes: Vec<(String, Vec<[f64; 3]>)>,
) -> PyResult<String> {
    if classes.is_empty() {
        return Err(value_error("classes: names no class"));
    }
    let mut specs = Vec::new();
    for (name, rows) in &classes {
        let kind = ObjectType::parse(name.trim());
        if !OPENPCDET_CLASSES.contains(&kind) {
            return Err(value_error(format!(
                "classes: unknown class {name:?} (OpenPCDet's are Car, Pedestrian, Cyclist, \
                 Van, Person_sitting, Truck)"
            )));
        }
        if rows.is_empty() {
            return Err(value_error(format!(
                "classes: {name:?} has no minimum overlap"
            )));
        }
        for row in rows {
            if let Some(v) = row.iter().find(|v| !(0.0..=1.0).contains(*v)) {
                return Err(value_error(format!(
                    "classes: {name:?} has a minimum overlap of {v}, outside [0, 1]"
                )));
            }
            specs.push(ClassSpec::devkit(kind.clone(), *row));
        }
    }
    let frames = annos_frames(gt_annos, dt_annos)?;
    let aos = openpcdet_computes_aos(&frames);
    let curves = py.detach(|| evaluate_specs(&frames, &specs, aos));
    let mut rows_of = curves.iter().zip(&specs);
    let mut out = Vec::new();
    for (name, rows) in &classes {
        let mut rows_json = Vec::new();
        let mut gt = [0; 3];
        for (cs, spec) in rows_of.by_ref().take(rows.len()) {
            let mut ap = serde_json::Map::new();
            let mut precision = serde_json::Map::new();
            for m in Metric::ALL {
                let c = &cs[m as usize];
                ap.insert(
                    m.name().into(),
                    serde_json::json!(ap_of(c, |c| Some(&c.precision))),
                );
                precision.insert(
                    m.name().into(),
                    serde_json::json!(c.iter().map(|c| &c.precision).collect::<Vec<_>>()),
                );
            }
            let bbox = &cs[Metric::Bbox as usize];
            if let Some(v) = ap_of(bbox, |c| c.aos.as_deref()) {
                ap.insert("aos".into(), serde_json::json!(v));
                precision.insert(
                    "aos".into(),
                    serde_json::json!(bbox.iter().map(|c| &c.aos).collect::<Vec<_>>()),
                );
            }
            gt = [0, 1, 2].map(|d| bbox[d].n_gt);
            rows_json.push(serde_json::json!({
                "min_overlap": spec.min_overlap,
                "ap": ap,
                "precision": precision,
            }));
        }
        let kind = ObjectType::parse(name.trim());
        out.push(serde_json::json!({"name": kind.as_str(), "gt": gt, "rows": rows_json}));
    }
    serde_json::to_string(&serde_json::json!({"aos": aos, "classes": out}))
        .map_err(|e| value_error(format!("serialising the report: {e}")))
}

/// The native module of `cu_kitti`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(evaluate_dirs, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_annos, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_openpcdet, m)?)?;
    m.add_class::<detect::PyDetector>()?;
    m.add_function(wrap_pyfunction!(detect::split_frames, m)?)?;
    m.add_function(wrap_pyfunction!(detect::calib_beside, m)?)?;
    m.add_function(wrap_pyfunction!(detect::bundle_info, m)?)?;
    m.add_function(wrap_pyfunction!(index_ops::fps, m)?)?;
    m.add_function(wrap_pyfunction!(index_ops::ball_query, m)?)?;
    m.add_function(wrap_pyfunction!(index_ops::three_nn, m)?)?;
    m.add_function(wrap_pyfunction!(index_ops::roi_pool, m)?)?;
    m.add_function(wrap_pyfunction!(index_ops::roi_pool_many, m)?)?;
    Ok(())
}
