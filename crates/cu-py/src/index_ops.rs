//! `cu_kitti._native.fps`, `ball_query`, `three_nn`, `roi_pool`, `roi_pool_many`: cu-infer's
//! index operations (the code `cu detect` runs, [`cu_infer::index_ops`]) for Python, so that
//! training uses the same implementation as inference (`cumodels.fast_ops`).
//!
//! Point arrays are float32 of shape `(N, 3)`, or batched `(..., N, 3)` (every leading index one
//! independent cloud; the arguments of one call share their leading shape), in the camera rect
//! frame, metres, as the network sees them. The work runs without the GIL and returns int64
//! indices (three-NN also float32 weights), with the rules of `models/src/cumodels/index_ops.py`
//! that the shared vectors `models/testdata/index_ops.json` pin. Ball query and three-NN use the
//! grid variants (`ball_query_grid`, `three_nn_grid`): the brute-force rules' results, faster.
//!
//! Bad input raises `ValueError` naming the argument: a wrong dtype or shape, a non-finite
//! value, a negative radius, fewer than 3 known points for three-NN.

use cu_infer::index_ops::{self, P3};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// Point clouds of one argument: `batch` leading dims, clouds of `n` points each, flattened.
struct Clouds {
    batch: Vec<usize>,
    n: usize,
    p: Vec<P3>,
}

impl Clouds {
    fn count(&self) -> usize {
        self.batch.iter().product()
    }
    fn cloud(&self, b: usize) -> &[P3] {
        &self.p[b * self.n..(b + 1) * self.n]
    }
}

fn shape_text(shape: &[usize]) -> String {
    let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
    format!("({})", dims.join(", "))
}

/// The clouds of `arr`, a float32 array of shape `(..., N, 3)` (at most `max_ndim` dims) with
/// finite values; `name` names it in errors.
fn clouds(name: &str, arr: &Bound<'_, PyAny>, max_ndim: usize) -> PyResult<Clouds> {
    let a = arr.cast::<PyArrayDyn<f32>>().map_err(|_| {
        PyValueError::new_err(format!(
            "{name}: expected a float32 numpy array of shape (N, 3), got {}",
            crate::detect::describe(arr)
        ))
    })?;
    let shape = a.shape().to_vec();
    if shape.len() < 2 || shape.len() > max_ndim || shape[shape.len() - 1] != 3 {
        let want = if max_ndim > 2 {
            "(N, 3) or (..., N, 3)"
        } else {
            "(N, 3)"
        };
        return Err(PyValueError::new_err(format!(
            "{name}: expected shape {want}, got a float32 array of shape {}",
            shape_text(&shape)
        )));
    }
    let ro = a.try_readonly()?;
    let view = ro.as_array();
    let mut p = Vec::with_capacity(view.len() / 3);
    let mut flat = view.iter();
    while let (Some(&x), Some(&y), Some(&z)) = (flat.next(), flat.next(), flat.next()) {
        let q = [x, y, z];
        if q.iter().any(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "{name}: point {} has a non-finite coordinate {q:?}",
                p.len()
            )));
        }
        p.push(q);
    }
    Ok(Clouds {
        batch: shape[..shape.len() - 2].to_vec(),
        n: shape[shape.len() - 2],
        p,
    })
}

/// Checks that two arguments have the same leading (batch) shape.
fn same_batch(a: (&str, &Clouds), b: (&str, &Clouds)) -> PyResult<()> {
    if a.1.batch == b.1.batch {
        return Ok(());
    }
    Err(PyValueError::new_err(format!(
        "{} and {}: the leading shapes differ, {} against {}",
        a.0,
        b.0,
        shape_text(&a.1.batch),
        shape_text(&b.1.batch)
    )))
}

/// `flat` as a numpy array of shape `batch + tail`.
fn shaped<'py, T: numpy::Element>(
    py: Python<'py>,
    flat: Vec<T>,
    batch: &[usize],
    tail: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let shape: Vec<usize> = batch.iter().chain(tail).copied().collect();
    PyArray1::from_vec(py, flat).reshape(shape)
}

/// Farthest point sampling: `m` indices of each cloud of `xyz` (float32 `(N, 3)` or
/// `(..., N, 3)`), the first 0, each next the point farthest from the chosen ones, ties to the
/// lowest index; indices repeat when `m > N`. Returns int64 `(..., m)` (`(..., 0)` for empty
/// clouds).
#[pyfunction]
pub fn fps<'py>(
    py: Python<'py>,
    xyz: &Bound<'py, PyAny>,
    m: usize,
) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
    let c = clouds("xyz", xyz, 8)?;
    let width = if c.n == 0 { 0 } else { m };
    let idx = py.detach(|| {
        (0..c.count())
            .flat_map(|b| index_ops::fps(c.cloud(b), m))
            .collect::<Vec<_>>()
    });
    shaped(py, idx, &c.batch, &[width])
}

/// Ball query: per centre the first `k` indices (in index order) of the points of its cloud
/// with squared distance `< radius**2`, padded with the first found (all zeros when none).
/// `xyz` `(..., N, 3)` and `centres` `(..., M, 3)`; returns int64 `(..., M, k)`.
#[pyfunction]
pub fn ball_query<'py>(
    py: Python<'py>,
    xyz: &Bound<'py, PyAny>,
    centres: &Bound<'py, PyAny>,
    radius: f64,
    k: usize,
) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
    if !(radius.is_finite() && radius >= 0.0) {
        return Err(PyValueError::new_err(format!(
            "radius: expected a finite radius >= 0, got {radius}"
        )));
    }
    let (p, c) = (clouds("xyz", xyz, 8)?, clouds("centres", centres, 8)?);
    same_batch(("xyz", &p), ("centres", &c))?;
    let idx = py.detach(|| {
        (0..p.count())
            .flat_map(|b| index_ops::ball_query_grid(p.cloud(b), c.cloud(b), radius, k))
            .collect::<Vec<_>>()
    });
    shaped(py, idx, &c.batch, &[c.n, k])
}

/// What [`three_nn`] returns: the neighbours' indices and their weights, `(..., N, 3)` each.
type NeighboursAndWeights<'py> = (Bound<'py, PyArrayDyn<i64>>, Bound<'py, PyArrayDyn<f32>>);

/// Three nearest known points of each unknown point (ascending squared distance, ties to the
/// lower index) and their normalised inverse-distance weights. `unknown` `(..., N, 3)`, `known`
/// `(..., M, 3)` with `M >= 3`; returns int64 and float32 `(..., N, 3)`.
#[pyfunction]
pub fn three_nn<'py>(
    py: Python<'py>,
    unknown: &Bound<'py, PyAny>,
    known: &Bound<'py, PyAny>,
) -> PyResult<NeighboursAndWeights<'py>> {
    let (u, k) = (clouds("unknown", unknown, 8)?, clouds("known", known, 8)?);
    same_batch(("unknown", &u), ("known", &k))?;
    if k.n < 3 {
        return Err(PyValueError::new_err(format!(
            "known: three-NN needs at least 3 known points, got {}",
            k.n
        )));
    }
    let (idx, w) = py.detach(|| {
        let (mut idx, mut w) = (Vec::new(), Vec::new());
        for b in 0..u.count() {
            if let Some((i, v)) = index_ops::three_nn_grid(u.cloud(b), k.cloud(b)) {
                idx.extend(i.into_iter().flatten());
                w.extend(v.into_iter().flatten());
            }
        }
        (idx, w)
    });
    Ok((
        shaped(py, idx, &u.batch, &[u.n, 3])?,
        shaped(py, w, &u.batch, &[u.n, 3])?,
    ))
}

/// A finite box `[x, y, z, h, w, l, ry]` and a finite `extra_width >= 0`, or a `ValueError`.
fn check_box(what: &str, b: &[f64; 7], extra_width: f64) -> PyResult<()> {
    if let Some(v) = b.iter().find(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what}: expected 7 finite values [x, y, z, h, w, l, ry], got {v} in {b:?}"
        )));
    }
    if !(extra_width.is_finite() && extra_width >= 0.0) {
        return Err(PyValueError::new_err(format!(
            "extra_width: expected a finite width >= 0, got {extra_width}"
        )));
    }
    Ok(())
}

/// ROI point pooling: `num_points` indices of the points of `xyz` (float32 `(N, 3)`) inside
/// `box` (`[x, y, z, h, w, l, ry]`, KITTI camera rect) enlarged by `extra_width` metres on
/// every side, and whether none was inside (then the indices are zeros). Returns (int64
/// `(num_points,)`, bool).
#[pyfunction]
#[pyo3(signature = (xyz, r#box, extra_width, num_points))]
pub fn roi_pool<'py>(
    py: Python<'py>,
    xyz: &Bound<'py, PyAny>,
    r#box: [f64; 7],
    extra_width: f64,
    num_points: usize,
) -> PyResult<(Bound<'py, PyArray1<i64>>, bool)> {
    check_box("box", &r#box, extra_width)?;
    let c = clouds("xyz", xyz, 2)?;
    let (idx, empty) = py.detach(|| index_ops::roi_pool(&c.p, &r#box, extra_width, num_points));
    Ok((PyArray1::from_vec(py, idx), empty))
}

/// What [`roi_pool_many`] returns: the pooled indices `(R, P)` and the empty flags `(R,)`.
type PooledAndEmpty<'py> = (Bound<'py, PyArrayDyn<i64>>, Bound<'py, PyArray1<bool>>);

/// [`roi_pool`] of each box of `boxes` (a sequence of `[x, y, z, h, w, l, ry]`): int64 `(R,
/// num_points)` and bool `(R,)`.
#[pyfunction]
pub fn roi_pool_many<'py>(
    py: Python<'py>,
    xyz: &Bound<'py, PyAny>,
    boxes: Vec<[f64; 7]>,
    extra_width: f64,
    num_points: usize,
) -> PyResult<PooledAndEmpty<'py>> {
    for (i, b) in boxes.iter().enumerate() {
        check_box(&format!("boxes[{i}]"), b, extra_width)?;
    }
    let c = clouds("xyz", xyz, 2)?;
    let (idx, empty) = py.detach(|| {
        let (mut idx, mut empty) = (Vec::new(), Vec::new());
        for b in &boxes {
            let (i, e) = index_ops::roi_pool(&c.p, b, extra_width, num_points);
            idx.extend(i);
            empty.push(e);
        }
        (idx, empty)
    });
    Ok((
        shaped(py, idx, &[boxes.len()], &[num_points])?,
        PyArray1::from_vec(py, empty),
    ))
}
