//! The error type of cu-infer: every message ends with the file it is about.

use std::path::PathBuf;

/// Errors of bundle loading, ONNX Runtime, pre- and post-processing.
#[derive(Debug, thiserror::Error)]
pub enum InferError {
    /// A file could not be read or written.
    #[error("cannot {op}: {source}: {}", path.display())]
    Io {
        /// What was attempted (`read`, `write`, ...).
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The model bundle is malformed or does not match the contract (version, hashes,
    /// tensor names and shapes).
    #[error("model bundle: {msg}: {}", path.display())]
    Bundle {
        /// What is wrong.
        msg: String,
        /// The bundle file (or directory) at fault.
        path: PathBuf,
    },
    /// `libonnxruntime.so` was not found or could not be loaded.
    #[error(
        "ONNX Runtime library: {msg} (set ORT_DYLIB_PATH to libonnxruntime.so, run `make venv`, \
         or `pip install onnxruntime==1.31.1` into .venv){}",
        path.as_ref().map(|p| format!(": {}", p.display())).unwrap_or_default()
    )]
    Library {
        /// What went wrong (where it was searched).
        msg: String,
        /// The library file, when one was found but failed to load.
        path: Option<PathBuf>,
    },
    /// ONNX Runtime refused to build a session or run a graph.
    #[error("ONNX Runtime: {msg}: {}", path.display())]
    Runtime {
        /// ONNX Runtime's message.
        msg: String,
        /// The graph (file inside the bundle).
        path: PathBuf,
    },
    /// An input scan or calibration cannot be used (empty, no point in the field of view...).
    #[error("{msg}: {}", path.display())]
    Input {
        /// What is wrong.
        msg: String,
        /// The input file.
        path: PathBuf,
    },
    /// An error from cu-core (parsing velodyne or calib files, writing results); its
    /// message already names the file.
    #[error(transparent)]
    Core(#[from] cu_core::CoreError),
    /// An option has a value it cannot take.
    #[error("{option}: {msg}")]
    InvalidOption {
        /// The option, as the command line spells it.
        option: &'static str,
        /// What is wrong.
        msg: String,
    },
}

/// `Result` with [`InferError`].
pub type Result<T> = std::result::Result<T, InferError>;

impl InferError {
    pub(crate) fn bundle(msg: impl Into<String>, path: impl Into<PathBuf>) -> Self {
        Self::Bundle {
            msg: msg.into(),
            path: path.into(),
        }
    }
    pub(crate) fn input(msg: impl Into<String>, path: impl Into<PathBuf>) -> Self {
        Self::Input {
            msg: msg.into(),
            path: path.into(),
        }
    }
}
