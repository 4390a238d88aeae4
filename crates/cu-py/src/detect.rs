//! `cu_kitti._native.Detector`: cu-infer's detector (the code path of `cu detect`) for Python.
//!
//! The bundle loads and its ONNX Runtime sessions start once, in the constructor; every
//! method then runs one frame through [`cu_infer::files::detect_frame`] (or
//! [`cu_infer::files::write_frame`], which writes the frame's KITTI result and sidecar as
//! `cu detect` does) without the GIL. Detections come back as the sidecar's JSON text
//! (serde's, the same fields and values as the file) that `cu_kitti.Detector` turns into
//! numpy arrays.
//!
//! Bad input raises `ValueError` naming what is wrong (the array's dtype or shape, a point's
//! index, the file); ONNX Runtime that cannot be loaded or fails raises `RuntimeError`;
//! output that cannot be written raises `OSError`.

use cu_core::kitti::VeloPoint;
use cu_core::{Calib, CoreError, layout};
use cu_infer::files::{self, FrameFiles, FrameJob};
use cu_infer::{Detector, DetectorOptions, InferError, Scan, StageTimes};
use numpy::{PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The calibration of `detect_points` without one: KITTI training frame 000001's calib
/// file, the one `cu synth` writes for every synthetic frame.
const DEFAULT_CALIB: &str = include_str!("../../cu-sim/data/kitti_calib_000001.txt");
/// What names [`DEFAULT_CALIB`] in sidecars and errors.
const DEFAULT_CALIB_NAME: &str = "<KITTI training 000001 calib>";

/// The Python exception of a detection error: `ValueError` for bad input (a scan, calib or
/// bundle that cannot be used, a missing file), `RuntimeError` for ONNX Runtime, `OSError`
/// for a file that cannot be written.
fn infer_error(e: InferError) -> PyErr {
    let msg = e.to_string();
    match &e {
        InferError::Library { .. } | InferError::Runtime { .. } => PyRuntimeError::new_err(msg),
        InferError::Io { op, source, .. } | InferError::Core(CoreError::Io { op, source, .. })
            if *op != "read" && source.kind() != std::io::ErrorKind::NotFound =>
        {
            PyOSError::new_err(msg)
        }
        _ => PyValueError::new_err(msg),
    }
}

/// What a detection returns to Python: the sidecar JSON, the KITTI result text and the stage
/// times ([`times_ms`]).
type Outputs = (String, String, Vec<(&'static str, f64)>);

/// A stage-time table as `(name, milliseconds)` pairs in pipeline order.
fn times_ms(t: &StageTimes) -> Vec<(&'static str, f64)> {
    t.stages()
        .iter()
        .map(|(n, d)| (*n, d.as_secs_f64() * 1e3))
        .collect()
}

/// What an argument is, for an error: `a float64 array of shape (3, 4)`, or its type's name.
pub(crate) fn describe(v: &Bound<'_, PyAny>) -> String {
    match (v.getattr("dtype"), v.getattr("shape")) {
        (Ok(d), Ok(s)) => format!("a {d} array of shape {s}"),
        _ => format!(
            "a {}",
            v.get_type()
                .name()
                .map_or_else(|_| "?".into(), |n| n.to_string())
        ),
    }
}

/// The points of an `(N, 4)` float32 array (any strides), every value finite.
fn points_of(points: &Bound<'_, PyAny>) -> PyResult<Vec<VeloPoint>> {
    let arr = points.cast::<PyArray2<f32>>().map_err(|_| {
        PyValueError::new_err(format!(
            "points: expected a float32 numpy array of shape (N, 4) (x, y, z, reflectance), got {}",
            describe(points)
        ))
    })?;
    let shape = arr.shape().to_vec();
    if shape.len() != 2 || shape[1] != 4 {
        let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
        return Err(PyValueError::new_err(format!(
            "points: expected shape (N, 4) (x, y, z, reflectance), got a float32 array of shape ({})",
            dims.join(", ")
        )));
    }
    let ro = arr.try_readonly()?;
    let view = ro.as_array();
    let mut out = Vec::with_capacity(shape[0]);
    for (i, row) in view.outer_iter().enumerate() {
        let p: VeloPoint = [row[0], row[1], row[2], row[3]];
        if p.iter().any(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "points: point {i} has a non-finite value {p:?}"
            )));
        }
        out.push(p);
    }
    Ok(out)
}

/// A finite, positive image size.
fn image_size_of(size: Option<(f64, f64)>, default: (f64, f64)) -> PyResult<(f64, f64)> {
    match size {
        None => Ok(default),
        Some((w, h)) if w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0 => Ok((w, h)),
        Some(s) => Err(PyValueError::new_err(format!(
            "image_size: expected (width, height) in pixels, both finite and > 0, got {s:?}"
        ))),
    }
}

/// cu-infer's detector with one ONNX Runtime session pair (one frame at a time; run several
/// detectors, one per process or Ray actor, to use more cores).
#[pyclass(frozen, module = "cu_kitti._native", name = "Detector")]
pub struct PyDetector {
    det: Detector,
}

impl PyDetector {
    fn default_size(&self) -> (f64, f64) {
        let s = self.det.config().points.image_size;
        (s[0], s[1])
    }

    /// The sidecar JSON, the KITTI result text and the stage times of one frame.
    fn outputs(f: &FrameFiles, json_name: &Path) -> PyResult<Outputs> {
        let json = f
            .sidecar
            .to_json(json_name)
            .map_err(|e| infer_error(e.into()))?;
        Ok((json, f.kitti_text(), times_ms(&f.times)))
    }
}

#[pymethods]
impl PyDetector {
    /// Loads the bundle directory `bundle` (or the one embedded in `cu`) and starts its
    /// sessions.
    #[new]
    #[pyo3(signature = (bundle=None, score_threshold=None))]
    fn new(
        py: Python<'_>,
        bundle: Option<PathBuf>,
        score_threshold: Option<f64>,
    ) -> PyResult<Self> {
        if let Some(t) = score_threshold
            && !(t.is_finite() && (0.0..=1.0).contains(&t))
        {
            return Err(PyValueError::new_err(format!(
                "score_threshold: must be in [0, 1], got {t}"
            )));
        }
        let mut opts = DetectorOptions::new(score_threshold, Some(1)).map_err(infer_error)?;
        opts.intra_threads = 1;
        let det = py
            .detach(|| {
                let b = cu_infer::run::load_bundle(bundle.as_deref())?;
                Detector::new(b, opts)
            })
            .map_err(infer_error)?;
        Ok(Self { det })
    }

    /// The bundle as `cu detect` names it (`model: ...`).
    #[getter]
    fn model(&self) -> String {
        self.det.bundle().describe()
    }

    /// The bundle's note on its uncertainty (what `cu detect` prints as `cu: note:`).
    #[getter]
    fn note(&self) -> Option<String> {
        self.det.bundle().uncertainty_note()
    }

    /// Where the bundle came from (its directory or the embedded name).
    #[getter]
    fn source(&self) -> PathBuf {
        self.det.bundle().source.clone()
    }

    /// The bundle digest (`model.digest.bundle` of its sidecars).
    #[getter]
    fn digest(&self) -> String {
        self.det.bundle().digest.bundle.clone()
    }

    /// The score threshold in use.
    #[getter]
    fn score_threshold(&self) -> f64 {
        self.det.score_threshold()
    }

    /// The image size used when a scan has no image beside it: the bundle's
    /// `points.image_size`.
    #[getter]
    fn default_image_size(&self) -> (f64, f64) {
        self.default_size()
    }

    /// Detects an `(N, 4)` float32 array of velodyne points with a calib file
    /// (`calib_path`), a calib file's text (`calib_text`) or, with neither, the KITTI
    /// calibration `cu synth` writes. `name` stands for the scan in the sidecar and errors.
    /// Returns the sidecar JSON, the KITTI result text and the stage times.
    #[pyo3(signature = (points, calib_path=None, calib_text=None, image_size=None, name=None))]
    fn detect_points(
        &self,
        py: Python<'_>,
        points: &Bound<'_, PyAny>,
        calib_path: Option<PathBuf>,
        calib_text: Option<String>,
        image_size: Option<(f64, f64)>,
        name: Option<PathBuf>,
    ) -> PyResult<Outputs> {
        let points = points_of(points)?;
        let image_size = image_size_of(image_size, self.default_size())?;
        let velodyne = name.unwrap_or_else(|| PathBuf::from("<points>"));
        let (calib, calib_name) = match (calib_path, calib_text) {
            (Some(_), Some(_)) => {
                return Err(PyValueError::new_err(
                    "calib: give a file or its text, not both",
                ));
            }
            (Some(p), None) => {
                if !p.is_file() {
                    return Err(PyValueError::new_err(format!(
                        "calib: no such file: {}",
                        p.display()
                    )));
                }
                (Calib::from_file(&p), p)
            }
            (None, Some(t)) => {
                let n = PathBuf::from("<calib text>");
                (Calib::parse(&t, &n), n)
            }
            (None, None) => {
                let n = PathBuf::from(DEFAULT_CALIB_NAME);
                (Calib::parse(DEFAULT_CALIB, &n), n)
            }
        };
        let calib = calib.map_err(|e| infer_error(e.into()))?;
        let job = FrameJob {
            velodyne: velodyne.clone(),
            calib: calib_name,
        };
        let scan = Scan {
            points,
            calib,
            image_size,
            path: velodyne,
        };
        let f = py
            .detach(|| files::detect_frame(&self.det, &job, &scan))
            .map_err(infer_error)?;
        Self::outputs(&f, &job.velodyne.with_extension("json"))
    }

    /// Detects a velodyne `.bin` file as `cu detect` does: its calib `calib` (default: the
    /// one beside it, `.../calib/<id>.txt`), the size of its image beside it when there is
    /// one. Returns the sidecar JSON, the KITTI result text and the stage times.
    #[pyo3(signature = (velodyne, calib=None))]
    fn detect_file(
        &self,
        py: Python<'_>,
        velodyne: PathBuf,
        calib: Option<PathBuf>,
    ) -> PyResult<Outputs> {
        let calib = calib.unwrap_or_else(|| layout::calib_beside(&velodyne));
        let job = FrameJob { velodyne, calib };
        let size = self.default_size();
        let f = py
            .detach(|| {
                let t0 = Instant::now();
                let scan = files::read_scan(&job, size)?;
                let read = t0.elapsed();
                let mut f = files::detect_frame(&self.det, &job, &scan)?;
                f.times.read = read;
                Ok::<_, InferError>(f)
            })
            .map_err(infer_error)?;
        Self::outputs(&f, &job.velodyne.with_extension("json"))
    }

    /// Detects a velodyne `.bin` file and writes `<out>/<id>.txt` and `<out>/<id>.json`
    /// exactly as `cu detect` does (each atomically), creating `out`. `data`: the file's
    /// bytes when they were read already (by Ray Data, say); `velodyne` still names the
    /// frame, and the calib and image are looked for beside it. Returns what was written:
    /// `frame`, `detections`, `kitti_lines`, `kitti`, `json` and `times` (ms per stage).
    #[pyo3(signature = (velodyne, out, calib=None, data=None))]
    fn write<'py>(
        &self,
        py: Python<'py>,
        velodyne: PathBuf,
        out: PathBuf,
        calib: Option<PathBuf>,
        data: Option<Bound<'py, PyBytes>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let calib = calib.unwrap_or_else(|| layout::calib_beside(&velodyne));
        let job = FrameJob { velodyne, calib };
        let size = self.default_size();
        let bytes: Option<&[u8]> = data.as_ref().map(|b| b.as_bytes());
        let done = py
            .detach(|| {
                std::fs::create_dir_all(&out).map_err(|e| InferError::Io {
                    op: "create directory",
                    path: out.clone(),
                    source: e,
                })?;
                let t0 = Instant::now();
                let scan = match bytes {
                    Some(b) => files::scan_from_bytes(&job, b, size)?,
                    None => files::read_scan(&job, size)?,
                };
                let read = t0.elapsed();
                let mut done = files::write_frame(&self.det, &job, &scan, &out)?;
                done.times.read = read;
                Ok::<_, InferError>(done)
            })
            .map_err(infer_error)?;
        let d = PyDict::new(py);
        d.set_item("frame", layout::frame_id(&job.velodyne))?;
        d.set_item("detections", done.detections)?;
        d.set_item("kitti_lines", done.kitti_lines)?;
        d.set_item("kitti", done.kitti)?;
        d.set_item("json", done.json)?;
        d.set_item("times", times_ms(&done.times))?;
        Ok(d)
    }
}

/// The frames of a KITTI split as `cu eval --data ROOT --split SPLIT` finds them: per id
/// `(id, velodyne, calib)`, in the split's order (`cu_core::KittiRoot`).
#[pyfunction]
pub fn split_frames(root: PathBuf, split: String) -> PyResult<Vec<(String, PathBuf, PathBuf)>> {
    let r = cu_core::KittiRoot::open(root).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let ids = r.read_split(&split).map_err(|e| infer_error(e.into()))?;
    Ok(ids
        .into_iter()
        .map(|id| {
            let (v, c) = (r.velodyne(&id), r.calib(&id));
            (id, v, c)
        })
        .collect())
}

/// The calib file `cu detect` reads for a scan given no `--calib`:
/// `.../velodyne/<id>.bin` -> `.../calib/<id>.txt`.
#[pyfunction]
pub fn calib_beside(velodyne: PathBuf) -> PathBuf {
    layout::calib_beside(&velodyne)
}

/// A bundle as `cu detect` names it, without starting ONNX Runtime: `(describe, note,
/// digest)` of the bundle directory `bundle` (or the embedded one).
#[pyfunction]
#[pyo3(signature = (bundle=None))]
pub fn bundle_info(
    py: Python<'_>,
    bundle: Option<PathBuf>,
) -> PyResult<(String, Option<String>, String)> {
    let b = py
        .detach(|| cu_infer::run::load_bundle(bundle.as_deref()))
        .map_err(infer_error)?;
    Ok((b.describe(), b.uncertainty_note(), b.digest.bundle.clone()))
}
