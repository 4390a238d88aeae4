//! ONNX Runtime, loaded at run time (`ort` with `load-dynamic`; nothing is downloaded at
//! build time): where `libonnxruntime.so` is looked for, the process-wide environment, and
//! sessions for the two graphs checked against the bundle's tensor names.

use crate::bundle::Bundle;
use crate::contract::{self, Dim, GraphTensors};
use crate::error::{InferError, Result};
use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{TensorElementType, ValueType};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// File names tried in a directory: `libonnxruntime.so` or `libonnxruntime.so.<version>`.
fn lib_in(dir: &Path) -> Option<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n == "libonnxruntime.so" || n.starts_with("libonnxruntime.so."))
        })
        .collect();
    found.sort();
    found.pop()
}

/// `libonnxruntime.so*` in `root/.venv/lib/python3*/site-packages/onnxruntime/capi/`.
fn lib_in_venv(root: &Path) -> Option<PathBuf> {
    let lib = root.join(".venv").join("lib");
    let mut pys: Vec<PathBuf> = std::fs::read_dir(&lib)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("python3"))
        })
        .collect();
    pys.sort();
    pys.iter()
        .rev()
        .find_map(|py| lib_in(&py.join("site-packages").join("onnxruntime").join("capi")))
}

/// Finds `libonnxruntime.so`: `ORT_DYLIB_PATH` if set (it must exist); else the project's
/// virtual environment `.venv/lib/python3*/site-packages/onnxruntime/capi/` in the current
/// directory or one above it, in the executable's directory or one above it, or in the
/// checkout cu-infer was built from; else beside the executable.
///
/// # Errors
/// [`InferError::Library`] saying where it looked and how to get one.
pub fn find_library() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(InferError::Library {
                msg: "ORT_DYLIB_PATH names no file".into(),
                path: Some(p),
            })
        };
    }
    let exe_dir = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf));
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    if let Some(d) = &exe_dir {
        roots.extend(d.ancestors().map(Path::to_path_buf));
    }
    // The checkout this crate was built from (its target directory may be elsewhere).
    roots.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."));
    if let Some(p) = roots.iter().find_map(|r| lib_in_venv(r)) {
        return Ok(p);
    }
    if let Some(p) = exe_dir.as_deref().and_then(lib_in) {
        return Ok(p);
    }
    Err(InferError::Library {
        msg: "libonnxruntime.so not found (looked at ORT_DYLIB_PATH, .venv/lib/python3*/site-packages/onnxruntime/capi/ \
              from the current directory and the executable upwards and in the build's checkout, and beside the executable)"
            .into(),
        path: None,
    })
}

type LoadFailure = (String, Option<PathBuf>);
static ENV: OnceLock<std::result::Result<(Environment, PathBuf), LoadFailure>> = OnceLock::new();

/// The process-wide ONNX Runtime environment, loading the library on first use
/// ([`find_library`]). Returns the library's path.
///
/// # Errors
/// [`InferError::Library`] if it is not found or fails to load (the failure is remembered:
/// one process loads at most one library).
pub fn environment() -> Result<(&'static Environment, &'static Path)> {
    let r = ENV.get_or_init(|| {
        let lib = find_library().map_err(|e| match e {
            InferError::Library { msg, path } => (msg, path),
            other => (other.to_string(), None),
        })?;
        let env = ort::init_from(&lib)
            .map_err(|e| (format!("cannot load it ({e})"), Some(lib.clone())))?
            .with_name("cu")
            .build()
            .map_err(|e| {
                (
                    format!("cannot create the environment ({e})"),
                    Some(lib.clone()),
                )
            })?;
        Ok((env, lib))
    });
    match r {
        Ok((env, lib)) => Ok((env, lib.as_path())),
        Err((msg, path)) => Err(InferError::Library {
            msg: msg.clone(),
            path: path.clone(),
        }),
    }
}

/// Sessions of both graphs of a bundle (one frame at a time: `run` needs `&mut`).
pub struct Graphs {
    /// Stage 1.
    pub rpn: Session,
    /// Stage 2.
    pub rcnn: Session,
}

fn dtype_name(t: &ValueType) -> String {
    match t.tensor_type() {
        Some(TensorElementType::Float32) => "float32".into(),
        Some(TensorElementType::Int64) => "int64".into(),
        Some(other) => format!("{other:?}"),
        None => format!("{t:?}"),
    }
}

/// Whether a graph's declared shape (`-1`: dynamic) fits the contract's: same rank, each
/// fixed dimension equal or dynamic, each named (`R`) dimension dynamic.
fn shape_fits(got: &[i64], want: &[Dim]) -> bool {
    got.len() == want.len()
        && got.iter().zip(want).all(|(g, w)| match w {
            Dim::Fixed(n) => *g == -1 || usize::try_from(*g).is_ok_and(|g| g == *n),
            Dim::Named(_) => *g == -1,
        })
}

/// Checks a session's inputs and outputs against model.json's lists: names in order, element
/// types and declared shapes ([`shape_fits`]); the error names the tensor.
fn check_io(s: &Session, want: &GraphTensors, path: &Path) -> Result<()> {
    let ins: Vec<&str> = s.inputs().iter().map(|o| o.name()).collect();
    let outs: Vec<&str> = s.outputs().iter().map(|o| o.name()).collect();
    let w_in: Vec<&str> = want.inputs.iter().map(|t| t.name.as_str()).collect();
    let w_out: Vec<&str> = want.outputs.iter().map(|t| t.name.as_str()).collect();
    if ins != w_in || outs != w_out {
        return Err(InferError::bundle(
            format!(
                "graph inputs {ins:?} / outputs {outs:?} differ from model.json's {w_in:?} / {w_out:?}"
            ),
            path,
        ));
    }
    for (kind, got, specs) in [
        ("input", s.inputs(), &want.inputs),
        ("output", s.outputs(), &want.outputs),
    ] {
        for (o, t) in got.iter().zip(specs) {
            let dtype = dtype_name(o.dtype());
            let shape: Vec<i64> = o
                .dtype()
                .tensor_shape()
                .map_or_else(Vec::new, |s| s.to_vec());
            if dtype != t.dtype || !shape_fits(&shape, &t.shape) {
                return Err(InferError::bundle(
                    format!(
                        "the graph's {kind} {} is {dtype} {shape:?} (-1: dynamic), model.json says {} {}",
                        t.name,
                        t.dtype,
                        contract::show_shape(&t.shape)
                    ),
                    path,
                ));
            }
        }
    }
    Ok(())
}

fn session(env: &Environment, bytes: &[u8], path: &Path, intra_threads: usize) -> Result<Session> {
    let err = |e: String| InferError::Runtime {
        msg: e,
        path: path.to_path_buf(),
    };
    Session::builder(env)
        .map_err(|e| err(e.to_string()))?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(|e| err(e.to_string()))?
        .with_intra_threads(intra_threads.max(1))
        .map_err(|e| err(e.to_string()))?
        .with_inter_threads(1)
        .map_err(|e| err(e.to_string()))?
        .with_intra_op_spinning(false)
        .map_err(|e| err(e.to_string()))?
        .commit_from_memory(bytes)
        .map_err(|e| err(e.to_string()))
}

impl Graphs {
    /// Builds both sessions with `intra_threads` threads each and checks their inputs and
    /// outputs (names, element types, declared shapes) against model.json.
    ///
    /// # Errors
    /// [`InferError::Library`], [`InferError::Runtime`] (a graph ONNX Runtime refuses) or
    /// [`InferError::Bundle`] (a name, type or shape differs; the message names the tensor).
    pub fn new(bundle: &Bundle, intra_threads: usize) -> Result<Self> {
        let (env, _) = environment()?;
        let rpn_path = bundle.source.join("rpn.onnx");
        let rcnn_path = bundle.source.join("rcnn.onnx");
        let rpn = session(env, &bundle.rpn_onnx, &rpn_path, intra_threads)?;
        check_io(&rpn, &bundle.model.tensors.rpn, &rpn_path)?;
        let rcnn = session(env, &bundle.rcnn_onnx, &rcnn_path, intra_threads)?;
        check_io(&rcnn, &bundle.model.tensors.rcnn, &rcnn_path)?;
        Ok(Self { rpn, rcnn })
    }
}
