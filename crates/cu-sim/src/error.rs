//! The error type of `cu-sim`.

use std::path::PathBuf;

/// Errors of the simulator. Messages put the file last, so that a CLI prints them as they
/// are.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The output directory exists, is not empty, and overwriting was not asked for.
    #[error("output directory is not empty (pass overwrite to write into it): {}", path.display())]
    NotEmpty {
        /// The directory.
        path: PathBuf,
    },
    /// A file or directory could not be read, created or written.
    #[error("{op} failed: {source}: {}", path.display())]
    Io {
        /// What was attempted.
        op: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An error of cu-core (parsing the calibration, writing a file atomically).
    #[error(transparent)]
    Core(#[from] cu_core::CoreError),
    /// A configuration value is out of its documented range.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// [`crate::synthesize_until`] was asked to stop: the frames written are whole, the split
    /// lists were not written.
    #[error("interrupted after {written} of {frames} frames (each written whole; no split lists written): {}", path.display())]
    Interrupted {
        /// Frames written whole.
        written: usize,
        /// Frames asked for.
        frames: usize,
        /// The dataset root.
        path: PathBuf,
    },
    /// parry3d refused a scene mesh (should not happen for the built-in scenes).
    #[error("could not build the scene mesh: {0}")]
    Mesh(String),
}

impl SimError {
    /// An I/O error on `path`.
    pub fn io(op: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            op,
            path: path.into(),
            source,
        }
    }
}
