//! The error type of `cu explain`'s library side.

use cu_core::CoreError;
use std::path::PathBuf;

/// Errors of loading `cu explain`'s inputs and writing its outputs. Messages put the file
/// last, as [`CoreError`]'s do.
#[derive(Debug, thiserror::Error)]
pub enum ExplainError {
    /// A KITTI file (label, calib, velodyne, split) is missing or malformed, or a value
    /// violates a precondition of cu-core.
    #[error(transparent)]
    Core(#[from] CoreError),
    /// A detection sidecar (`<id>.json` of `cu detect`) is malformed.
    #[error("{msg}: {}", path.display())]
    Sidecar {
        /// The sidecar.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// A sidecar was not written by the bundle the analysis requires
    /// ([`super::origin::RequiredBundle`]).
    #[error("{msg}: {}", path.display())]
    OtherBundle {
        /// The sidecar.
        path: PathBuf,
        /// Who wrote it and who should have.
        msg: String,
    },
    /// A groups file of the claims' bootstrap is unreadable or does not cover the split.
    #[error(transparent)]
    Bootstrap(#[from] crate::bootstrap::BootstrapError),
    /// A file or directory could not be read or written.
    #[error("{op} failed: {source}: {}", path.display())]
    Io {
        /// What was attempted.
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An option has a value it cannot take.
    #[error("{option}: {msg}")]
    InvalidOption {
        /// The option, as the command line spells it.
        option: &'static str,
        /// What is wrong.
        msg: String,
    },
    /// A path that must be a directory is not one.
    #[error("{what} not found: {}", path.display())]
    NotADirectory {
        /// What the directory is for.
        what: &'static str,
        /// The path.
        path: PathBuf,
    },
    /// The split names no frame.
    #[error("the split lists no frame: {}", path.display())]
    EmptySplit {
        /// The split list.
        path: PathBuf,
    },
    /// No frame of the split has a detection sidecar in the detection directory.
    #[error(
        "no detection sidecar <id>.json of the split's {frames} frames is in the detection directory (run `cu detect --out DIR` first): {}",
        path.display()
    )]
    NoSidecars {
        /// The detection directory.
        path: PathBuf,
        /// Frames in the split.
        frames: usize,
    },
    /// A configuration value is out of range (named in the message).
    #[error("invalid configuration: {0}")]
    Config(String),
}

/// `Result` with [`ExplainError`].
pub type Result<T, E = ExplainError> = std::result::Result<T, E>;
